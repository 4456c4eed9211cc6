"""The data-set builder: split by CMU subject, seeded (same shard, same output), resumable."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("moderngl")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def builder():
    spec = importlib.util.spec_from_file_location("build_synth", REPO / "scripts" / "build_synth.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _subject_splits(cmu_dir: Path) -> dict[str, str]:
    rows = csv.DictReader(open(cmu_dir / "manifest.tsv"), delimiter="\t")
    return {r["subject"]: r["split"] for r in rows if r["path"].endswith(".amc.gz")}


def test_shards_split_by_subject_are_seeded_and_resumable(builder, tmp_path, cmu_dir, capsys):
    splits = _subject_splits(cmu_dir)
    assert {"train", "val"} <= set(splits.values())
    args = ["--images", "6", "--shard-size", "3", "--val-fraction", "0.5", "--width", "64", "--height", "64"]
    for modality in ("rgb", "depth"):
        assert builder.main(["--modality", modality, "--out", str(tmp_path / "a"), *args]) == 0
    rows = list(csv.DictReader(open(tmp_path / "a" / "manifest.tsv"), delimiter="\t"))
    assert sorted((r["modality"], r["split"]) for r in rows) == [("depth", "train"), ("depth", "val"),
                                                                   ("rgb", "train"), ("rgb", "val")]
    for row in rows:
        document = json.loads((tmp_path / "a" / row["path"] / "annotations.json").read_text())
        assert len(document["images"]) == 3
        for image in document["images"]:  # val subjects are never in a train shard, nor the reverse
            assert splits[image["subject"]] == row["split"]
            assert (tmp_path / "a" / row["path"] / image["file_name"]).stat().st_size > 0
    # resumable: a second run finds every shard done and rewrites nothing
    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "a").glob("*/*/shard_*/annotations.json")}
    capsys.readouterr()
    assert builder.main(["--modality", "rgb", "--out", str(tmp_path / "a"), *args]) == 0
    assert "2 shards done, 0 to build" in capsys.readouterr().err
    assert stamp == {p: p.stat().st_mtime_ns for p in stamp}
    # seeded: the same shard built elsewhere has the same ground truth
    assert builder.main(["--modality", "rgb", "--out", str(tmp_path / "b"), "--shards", "1:2", *args]) == 0
    a = json.loads((tmp_path / "a" / "rgb" / "train" / "shard_00000" / "annotations.json").read_text())
    b = json.loads((tmp_path / "b" / "rgb" / "train" / "shard_00000" / "annotations.json").read_text())
    assert [x["keypoints"] for x in a["annotations"]] == [x["keypoints"] for x in b["annotations"]]
    assert [x["camera"] for x in a["images"]] == [x["camera"] for x in b["images"]]


def test_shards_on_the_local_engine_equal_the_serial_build(builder, tmp_path, cmu_dir):
    args = ["--modality", "rgb", "--images", "4", "--shard-size", "2", "--val-fraction", "0.5",
            "--width", "48", "--height", "48"]
    assert builder.main([*args, "--out", str(tmp_path / "serial")]) == 0
    assert builder.main([*args, "--out", str(tmp_path / "pooled"), "--engine", "local", "--workers", "2"]) == 0
    for split in ("train", "val"):
        a = json.loads((tmp_path / "serial" / "rgb" / split / "shard_00000" / "annotations.json").read_text())
        b = json.loads((tmp_path / "pooled" / "rgb" / split / "shard_00000" / "annotations.json").read_text())
        assert a["annotations"] == b["annotations"] and a["images"] == b["images"]
    assert (tmp_path / "pooled" / "manifest.tsv").read_text().count("\n") == 3
