"""The command line on real files: info, render, export on every shared CMU clip; exit codes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import pytest
from conftest import REPO, data_root

from videomocap.bvh import read_bvh
from videomocap.cli import main

CMU = data_root() / "cmu"
AMC_FILES = sorted(CMU.glob("*/*.amc.gz"))
ASF_FILES = sorted(CMU.glob("*/*.asf.gz"))
needs_cmu = pytest.mark.skipif(not CMU.exists() and os.environ.get("CI") != "true", reason=f"no CMU data at {CMU}")


def manifest() -> dict[str, dict]:
    rows = [line.split("\t") for line in (CMU / "manifest.tsv").read_text().splitlines()]
    header = rows[0]
    return {row[0]: dict(zip(header, row, strict=True)) for row in rows[1:]}


@needs_cmu
def test_info_on_every_clip_and_skeleton(capsys, cmu_dir):
    rows = manifest()
    assert main(["info", "--json", *map(str, ASF_FILES + AMC_FILES)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(ASF_FILES) + len(AMC_FILES)
    for line in lines:
        info = json.loads(line)
        relative = os.path.relpath(info["file"], CMU)
        if info["type"] == "asf":
            assert info["bones"] == 30 and info["dofs"] == 62 and 1.3 < info["height_m"] < 2.1
            continue
        row = rows[relative]
        assert info["frames"] == int(row["frames"]) and info["fps"] == float(row["fps"])
        assert info["duration_s"] == pytest.approx(float(row["seconds"]), abs=2e-3)
        assert 1.0 < info["max_pose_height_m"] < 2.5


@needs_cmu
def test_render_and_export_on_every_clip(tmp_path, cmu_dir):
    for path in AMC_FILES:
        sheet = tmp_path / f"{path.name}.png"
        assert main(["render", "--amc", str(path), "-o", str(sheet), "--size", "160x120", "--frames", "4"]) == 0
        assert cv2.imread(str(sheet)).shape == (120, 640, 3)
        bvh = tmp_path / f"{path.name}.bvh"
        assert main(["export", "--amc", str(path), "-o", str(bvh)]) == 0
        parsed = read_bvh(bvh)
        assert parsed.values.shape[0] == int(manifest()[os.path.relpath(path, CMU)]["frames"])
        bvh.unlink()


@needs_cmu
def test_render_animation_through_the_cli(tmp_path, cmu_dir):
    out = tmp_path / "walk.mp4"
    clip = CMU / "07" / "07_01.amc.gz"
    assert (
        main(
            [
                "render",
                "--amc",
                str(clip),
                "--asf",
                str(CMU / "07" / "07.asf.gz"),
                "-o",
                str(out),
                "--view",
                "side",
                "--size",
                "320x240",
            ]
        )
        == 0
    )
    assert out.stat().st_size > 10_000


def test_errors_are_one_line_with_exit_codes(tmp_path):
    def run(*args):
        result = subprocess.run(
            [sys.executable, "-m", "videomocap", *args], capture_output=True, text=True, cwd=tmp_path
        )
        return result.returncode, result.stderr.strip()

    code, err = run("info", "missing.amc")
    assert code == 1 and err.count("\n") == 0 and "missing.amc" in err and "Traceback" not in err
    (tmp_path / "bad.asf").write_text(":version 1.10\n:bonedata\n  begin\n     name x\n  end\n")
    code, err = run("info", "bad.asf")
    assert code == 1 and "bad.asf" in err and "direction" in err and "Traceback" not in err
    code, err = run("export", "--amc", "x.amc", "-o", "x.txt")
    assert code == 2 and "must end in .bvh" in err
    code, err = run("render")
    assert code == 2 and "required" in err
    code, _ = run()
    assert code == 2
    help_run = subprocess.run([sys.executable, "-m", "videomocap", "--help"], capture_output=True, text=True)
    assert help_run.returncode == 0 and "render" in help_run.stdout


def test_demo_input_is_bundled_and_runs(tmp_path):
    data = REPO / "videomocap" / "data"
    assert (data / "07.asf.gz").exists() and (data / "07_01.amc.gz").exists()
    out = tmp_path / "demo.png"
    assert main(["render", "--asf", str(data / "07.asf.gz"), "--amc", str(data / "07_01.amc.gz"), "-o", str(out)]) == 0
    assert (
        main(
            [
                "export",
                "--asf",
                str(data / "07.asf.gz"),
                "--amc",
                str(data / "07_01.amc.gz"),
                "-o",
                str(tmp_path / "d.bvh"),
            ]
        )
        == 0
    )
