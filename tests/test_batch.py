"""Batch runs on the local engine: inputs, manifest, resume, failures, a killed worker, Ctrl-C.

The inputs are real: six short clips rendered by the project's synth tool from the bundled CMU
clip (four H.264 videos in two folders, a JPEG image folder, a Kinect-like depth sequence), an
mp4 cut short (corrupt), a missing path, and OpenCV-written noise videos long enough to be
interrupted. The ``decode`` task's outputs are checked against frames decoded here with OpenCV
directly; ``export-bvh`` against ``write_bvh`` called here. ``test_batch_ray.py`` runs the same
batch on Ray and compares bytes with this engine's.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import REPO

from videomocap.batch import (
    MANIFEST,
    TASKS,
    append_manifest,
    expand_inputs,
    output_paths,
    read_manifest,
    run_batch,
    sum_statistics,
)
from videomocap.cli import main
from videomocap.engines.local import LocalEngine

DEMO_ASF = REPO / "videomocap" / "data" / "07.asf.gz"
DEMO_AMC = REPO / "videomocap" / "data" / "07_01.amc.gz"
GOOD = ["a/clip0.mp4", "a/clip1.mp4", "b/clip2.mp4", "b/clip3.mp4", "b/seq4", "depth5"]


def render_inputs(root: Path) -> Path:
    """``root/inputs``: the six synth clips of ``GOOD``, ``a/broken.mp4`` (clip0 cut to a third);
    beside each video its renderer's ``STEM.annotations.json`` (true keypoints, for capture)."""
    from videomocap.synth.clip import synthesize_clip
    from videomocap.synth.render import Renderer

    renders, inputs = root / "renders", root / "inputs"
    renderer = Renderer()
    for i in range(6):
        synthesize_clip(DEMO_ASF, DEMO_AMC, renders / f"c{i}", modalities=("rgb", "depth") if i == 5 else ("rgb",),
                        every=9, seed=i, video=i < 4, width=96, height=72, max_frames=5, renderer=renderer)
    for folder in ("a", "b"):
        (inputs / folder).mkdir(parents=True)
    for i in range(4):
        shutil.copy(renders / f"c{i}" / "rgb.mp4", inputs / GOOD[i])
        shutil.copy(renders / f"c{i}" / "annotations.json", inputs / GOOD[i].replace(".mp4", ".annotations.json"))
    shutil.copy(renders / "c0" / "annotations.json", inputs / "a" / "broken.annotations.json")
    shutil.copytree(renders / "c4" / "rgb", inputs / "b" / "seq4")
    shutil.copytree(renders / "c5" / "depth", inputs / "depth5" / "depth")
    shutil.copy(renders / "c5" / "intrinsics.json", inputs / "depth5" / "intrinsics.json")
    data = (inputs / "a" / "clip0.mp4").read_bytes()
    (inputs / "a" / "broken.mp4").write_bytes(data[: len(data) // 3])
    return inputs


def noise_videos(folder: Path, count: int, frames: int = 100) -> list[Path]:
    """``count`` mp4v videos of 320 x 240 noise (100 frames take 30-300 ms to decode, depending
    on the hour; the noise is drawn for 10 frames and rolled, as drawing is slower than coding)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    paths = []
    for k in range(count):
        path = folder / f"noise{k}.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
        base = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
        noise = [rng.integers(0, 40, (240, 320, 3), dtype=np.uint8) for _ in range(min(frames, 10))]
        for i in range(frames):
            writer.write(np.roll(base, 3 * i + k, axis=1) ^ np.roll(noise[i % len(noise)], i, axis=0))
        writer.release()
        paths.append(path)
    return paths


def expected_digest(path: Path) -> tuple[int, str]:
    """Frames and sha256 of all pixels, decoded here without videomocap.sources: RGB uint8 for
    videos and image folders; float32 metres with NaN for 0 for a depth sequence (1 mm units)."""
    digest, frames = hashlib.sha256(), 0
    if path.is_file():
        capture = cv2.VideoCapture(str(path))
        while True:
            ok, bgr = capture.read()
            if not ok:
                break
            digest.update(np.ascontiguousarray(bgr[..., ::-1]).tobytes())
            frames += 1
        capture.release()
    elif (path / "depth").is_dir():
        for file in sorted((path / "depth").iterdir()):
            units = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
            assert units.dtype == np.uint16
            depth = units.astype(np.float32) * np.float32(0.001)
            depth[units == 0] = np.nan
            digest.update(depth.tobytes())
            frames += 1
    else:
        for file in sorted(path.iterdir()):
            digest.update(np.ascontiguousarray(cv2.imread(str(file))[..., ::-1]).tobytes())
            frames += 1
    return frames, digest.hexdigest()


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def last_records(outdir: Path) -> dict[str, dict]:
    return {r["input"]: r for r in read_manifest(outdir / MANIFEST)}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    return render_inputs(tmp_path_factory.mktemp("batch"))


@pytest.fixture(scope="module")
def local_run(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    summary = run_batch([str(inputs), str(inputs / "gone.mp4")], out, task="decode", engine="local", workers=2,
                        progress=False)
    return out, summary


def test_expand_inputs_files_folders_globs_and_lists(tmp_path):
    for name in ("v/a/x.mp4", "v/a/x.avi", "v/b/y.mkv", "v/b/take.oni", "v/b/notes.txt", "v/seq/000001.png",
                 "v/d/depth/000001.png", "v/d/intrinsics.json", "v/.hidden/z.mp4", "v/out/old.overlay.mp4"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    listing = tmp_path / "list.txt"
    listing.write_text("# wanted\nv/b/y.mkv\n\nv/seq\nv/none.mp4\n")
    specs = [str(tmp_path / "v"), str(tmp_path / "v/a/x.mp4"), str(tmp_path / "v/*/*.mkv"), str(listing),
             str(tmp_path / "v/nothing*.mp4"), str(tmp_path / "gone.mp4")]
    found = expand_inputs(specs, exclude=[tmp_path / "v" / "out"])
    good = [str(i.relative) for i in found if i.error is None]
    # each once (the folder, the file, the glob and the list overlap), sorted, below the common folder
    assert good == ["a/x.avi", "a/x.mp4", "b/take.oni", "b/y.mkv", "d", "seq"]
    errors = sorted(i.error for i in found if i.error)
    assert len(errors) == 3
    assert any("gone.mp4: no such file" in e for e in errors)
    assert any("none.mp4: no such file" in e for e in errors)
    assert any("no file matches" in e and "nothing*" in e for e in errors)
    outputs = output_paths(found, TASKS["capture"], {"overlay": True})
    by_relative = {str(i.relative): outputs[i.key] for i in found if i.error is None}
    # one stem twice in a folder keeps the extension; others are STEM.SUFFIX
    assert by_relative["a/x.mp4"]["amc"] == "a/x_mp4.amc" and by_relative["a/x.avi"]["amc"] == "a/x_avi.amc"
    assert by_relative["b/y.mkv"] == {"amc": "b/y.amc", "asf": "b/y.asf", "joints": "b/y.joints.json",
                                      "overlay": "b/y.overlay.mp4"}
    assert by_relative["d"]["joints"] == "d.joints.json"
    assert "overlay" not in output_paths(found, TASKS["capture"], {})[found[0].key]


def test_keypoint_file_templates_resolve_beside_each_input(tmp_path):
    from videomocap.engines.tasks import keypoints_for

    video = tmp_path / "a" / "clip.v2.mp4"
    assert keypoints_for("{stem}.keypoints.json", video) == str(tmp_path / "a" / "clip.v2.keypoints.json")
    assert keypoints_for("{dir}/annotations.json", video) == str(tmp_path / "a" / "annotations.json")
    assert keypoints_for("kp/{name}.json", video) == str(tmp_path / "a" / "kp" / "clip.v2.mp4.json")
    assert keypoints_for("/abs/{stem}.json", video) == "/abs/clip.v2.json"
    assert keypoints_for("{stem}.json", tmp_path / "seq") == str(tmp_path / "seq.json")


def test_manifest_appends_whole_lines_and_drops_a_torn_last_line(tmp_path):
    path = tmp_path / MANIFEST
    append_manifest(path, {"input": "a", "status": "ok"})
    append_manifest(path, {"input": "b", "status": "failed", "error": "x\ny"})
    assert [r["input"] for r in read_manifest(path)] == ["a", "b"]
    with open(path, "ab") as handle:
        handle.write(b'{"input": "c", "sta')  # a write cut by a power failure
    assert [r["input"] for r in read_manifest(path)] == ["a", "b"]
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(path, out / MANIFEST)
    run_batch([str(tmp_path / "none.mp4")], out, task="decode", progress=False)
    lines = (out / MANIFEST).read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(json.loads(line) for line in lines[:-1])  # the torn line was cut
    assert [r["input"] for r in read_manifest(out / MANIFEST)] == ["a", "b", str(tmp_path / "none.mp4")]


def test_local_batch_does_the_good_inputs_and_fails_the_bad_ones(inputs, local_run):
    out, summary = local_run
    assert (summary.ok, summary.failed, summary.skipped, summary.inputs) == (6, 2, 0, 8)
    records = read_manifest(out / MANIFEST)
    assert len(records) == 8 and len({r["input"] for r in records}) == 8
    latest = last_records(out)
    for relative in GOOD:
        record = latest[str(inputs / relative)]
        assert record["status"] == "ok" and record["error"] is None, record
        assert record["relative"] == relative
        frames, digest = expected_digest(inputs / relative)
        assert frames == 5 and record["frames"] == frames
        output = out / record["outputs"]["frames"]["path"]
        assert output == out / f"{relative.rsplit('.', 1)[0] if '.' in relative else relative}.frames.json"
        assert record["outputs"]["frames"]["sha256"] == sha256(output)
        assert json.loads(output.read_text())["pixels_sha256"] == digest
        if (inputs / relative).is_file():
            assert record["input_sha256"] == sha256(inputs / relative)
        assert record["versions"]["videomocap"] and record["versions"]["opencv"] == cv2.__version__
        assert record["timings"]["decode_s"] > 0 and record["timings"]["total_s"] >= record["timings"]["decode_s"]
        assert record["worker"]["pid"] != os.getpid() and record["engine"] == "local"
    broken = latest[str(inputs / "a" / "broken.mp4")]
    assert broken["status"] == "failed" and broken["error"].startswith("SourceError: ")
    assert "broken.mp4" in broken["error"] and "corrupt or truncated" in broken["error"]
    missing = latest[str(inputs / "gone.mp4")]
    assert missing["status"] == "failed" and "no such file" in missing["error"]
    assert not (out / "a" / "broken.frames.json").exists()


def test_rerun_skips_what_is_done_and_redoes_what_changed(inputs, local_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(local_run[0], out)
    changed = tmp_path / "inputs"
    shutil.copytree(inputs, changed)
    # the manifest names the original inputs: point a copy at the copied tree
    text = (out / MANIFEST).read_text().replace(str(inputs), str(changed))
    (out / MANIFEST).write_text(text)
    summary = run_batch([str(changed), str(changed / "gone.mp4")], out, task="decode", workers=2, progress=False)
    assert (summary.ok, summary.failed, summary.skipped) == (0, 2, 6)  # failed ones are tried again
    records = read_manifest(out / MANIFEST)
    skipped = [r for r in records if r["status"] == "skipped"]
    assert len(skipped) == 6 and all(r["outputs"]["frames"]["sha256"] for r in skipped)
    # new content under the same name: redone; the others skipped again
    shutil.copy(changed / "b" / "clip2.mp4", changed / "a" / "clip1.mp4")
    summary = run_batch([str(changed)], out, task="decode", workers=2, progress=False)
    assert (summary.ok, summary.failed, summary.skipped) == (1, 1, 5)
    latest = last_records(out)
    redone = latest[str(changed / "a" / "clip1.mp4")]
    assert redone["status"] == "ok" and redone["input_sha256"] == sha256(changed / "b" / "clip2.mp4")
    assert json.loads((out / "a" / "clip1.frames.json").read_text())["pixels_sha256"] == \
        expected_digest(changed / "b" / "clip2.mp4")[1]
    # other options: everything redone
    summary = run_batch([str(changed)], out, task="decode", options={"note": 1}, workers=2, progress=False)
    assert (summary.ok, summary.skipped) == (6, 0)


def test_outputs_do_not_depend_on_the_worker_count(inputs, local_run, tmp_path):
    out = tmp_path / "one"
    run_batch([str(inputs)], out, task="decode", workers=1, progress=False)
    for relative in GOOD:
        name = f"{relative.rsplit('.', 1)[0] if '.' in relative else relative}.frames.json"
        assert (out / name).read_bytes() == (local_run[0] / name).read_bytes()


def test_a_killed_local_worker_loses_and_duplicates_nothing(tmp_path):
    videos = noise_videos(tmp_path / "noise", 6)
    engine = LocalEngine(2)
    killed = []

    def kill_one(outcome):
        if not killed:
            pid = engine.worker_pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    out = tmp_path / "out"
    with engine:
        summary = run_batch([str(tmp_path / "noise")], out, task="decode", engine=engine, progress=False,
                            on_outcome=kill_one)
    assert killed and summary.ok == 6 and summary.failed == 0
    records = read_manifest(out / MANIFEST)
    assert sorted(r["input"] for r in records) == sorted(str(v) for v in videos)  # each once
    assert any(r["attempts"] > 1 for r in records)  # the kill hit items in flight, which were rerun
    assert killed[0] not in {r["worker"]["pid"] for r in records if r["attempts"] > 1}
    for video in videos:
        frames, digest = expected_digest(video)
        assert json.loads((out / f"{video.stem}.frames.json").read_text())["pixels_sha256"] == digest


def sigint_then_rerun(videos_dir: Path, out: Path, extra: list[str]) -> tuple[list[dict], list[dict]]:
    """Start ``videomocap batch`` on ``videos_dir``, SIGINT it after its first manifest line,
    then rerun it to the end; returns the manifest after each run (checked to be whole)."""
    command = [sys.executable, "-m", "videomocap", "batch", str(videos_dir), "-o", str(out), "--task", "decode",
               "--no-progress", *extra]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if (out / MANIFEST).exists() and (out / MANIFEST).read_bytes().count(b"\n") >= 1:
            break
        time.sleep(0.01)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr, stderr
    data = (out / MANIFEST).read_bytes()
    assert data.endswith(b"\n")
    first = [json.loads(line) for line in data.splitlines()]
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    second = [json.loads(line) for line in (out / MANIFEST).read_bytes().splitlines()]
    return first, second


def check_resumed(videos: list[Path], out: Path, first: list[dict], second: list[dict]) -> None:
    done = {r["input"] for r in first}
    assert all(r["status"] == "ok" for r in first) and len(done) == len(first)
    assert 1 <= len(done) < len(videos), "SIGINT came after the batch ended: not a test of interruption"
    assert second[: len(first)] == first  # nothing rewritten
    later = second[len(first):]
    assert sorted(r["input"] for r in later if r["status"] == "skipped") == sorted(done)
    assert sorted(r["input"] for r in later if r["status"] == "ok") == sorted({str(v) for v in videos} - done)
    for video in videos:
        assert json.loads((out / f"{video.stem}.frames.json").read_text())["pixels_sha256"] == \
            expected_digest(video)[1]


def test_sigint_mid_batch_then_rerun_skips_the_finished_inputs(tmp_path):
    # 16 x 300 frames: on a fast hour 100 frames decode in 30 ms, and 8 x 100 could all finish
    # between the first manifest line and the SIGINT's arrival
    videos = noise_videos(tmp_path / "noise", 16, frames=300)
    out = tmp_path / "out"
    first, second = sigint_then_rerun(tmp_path / "noise", out, ["--workers", "1"])
    check_resumed(videos, out, first, second)


def test_a_workers_memory_stays_flat_whatever_the_video_length(tmp_path):
    peaks = {}
    for frames in (20, 300):  # 300 frames of 640 x 480 RGB held in memory would be 276 MB
        folder = tmp_path / f"v{frames}"
        folder.mkdir()
        writer = cv2.VideoWriter(str(folder / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 480))
        ramp = np.tile(np.arange(640, dtype=np.uint8)[None, :, None], (480, 1, 3))
        for i in range(frames):
            writer.write(np.roll(ramp, 7 * i, axis=1))
        writer.release()
        with LocalEngine(1) as engine:  # a fresh worker per length
            summary = run_batch([str(folder)], tmp_path / f"out{frames}", task="decode", engine=engine,
                                progress=False)
        assert summary.ok == 1 and summary.frames == frames
        peaks[frames] = read_manifest(tmp_path / f"out{frames}" / MANIFEST)[0]["worker"]["max_rss_mb"]
    assert peaks[20] > 0 and peaks[300] - peaks[20] < 40, peaks


def test_models_load_once_per_worker_and_export_bvh_matches_write_bvh(tmp_path):
    from videomocap.bvh import write_bvh
    from videomocap.skeleton import load_amc, load_asf

    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(DEMO_ASF, clips / "07.asf.gz")
    for k in range(6):
        shutil.copy(DEMO_AMC, clips / f"07_{k:02d}.amc.gz")
    out = tmp_path / "out"
    summary = run_batch([str(clips)], out, task="export-bvh", workers=2, progress=False)
    assert summary.ok == 6
    records = read_manifest(out / MANIFEST)
    # the ASF is the one "model" here: each worker loaded it once, whatever the number of clips
    assert all(r["worker"]["models_loaded"] == 1 for r in records)
    assert len({r["worker"]["pid"] for r in records}) <= 2
    expected = tmp_path / "expected.bvh"
    write_bvh(expected, load_amc(DEMO_AMC, load_asf(DEMO_ASF)))
    for k in range(6):
        assert (out / f"07_{k:02d}.bvh").read_bytes() == expected.read_bytes()


def test_prior_statistics_on_the_engine_equal_the_sequential_sums(tmp_path):
    from videomocap.prior.build import Clip
    from videomocap.prior.build import sum_statistics as sequential

    clips = [Clip(DEMO_AMC, DEMO_ASF, 120.0, subject) for subject in ("07", "08", "07")]
    per_subject, failures = sum_statistics(clips, engine="local", workers=2, progress=False)
    assert not failures
    reference = sequential(clips)
    assert list(per_subject) == list(reference) == ["07", "08"]
    for subject, stats in reference.items():
        mine = per_subject[subject]
        assert (mine.n, mine.n_accel, mine.clips) == (stats.n, stats.n_accel, stats.clips)
        for name in ("sum_x", "sum_xx", "sum_aa"):
            np.testing.assert_allclose(getattr(mine, name), getattr(stats, name), rtol=1e-12, atol=1e-9)
    bad = Clip(tmp_path / "missing.amc", DEMO_ASF, 120.0, "09")
    per_subject, failures = sum_statistics([*clips, bad], engine="local", workers=2, progress=False)
    assert list(per_subject) == ["07", "08"] and failures[0][0] == str(bad.amc) and "missing.amc" in failures[0][1]


def test_cli_batch_exit_codes(inputs, tmp_path, capsys):
    assert main(["batch", str(inputs / "b"), "-o", str(tmp_path / "o"), "--task", "decode", "--no-progress",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ok"] == 3 and summary["failed"] == 0 and summary["frames"] == 15
    assert main(["batch", str(inputs / "gone.mp4"), "-o", str(tmp_path / "o"), "--task", "decode"]) == 1
    assert "no such file" in capsys.readouterr().out
    assert main(["batch", str(inputs), "-o", str(tmp_path / "o"), "--task", "nope"]) == 2
    assert main(["batch", str(inputs), "-o", str(tmp_path / "o"), "--address", "auto"]) == 2
    assert main(["batch", str(inputs), "-o", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert main(["batch", str(inputs), "-o", str(tmp_path / "o"), "--option", "novalue"]) == 2


def test_a_second_batch_on_the_same_outdir_is_refused(inputs, tmp_path, capsys):
    import fcntl

    from videomocap.batch import BatchBusy

    out = tmp_path / "out"
    out.mkdir()
    with open(out / ".batch.lock", "a+") as held:  # as a running driver holds it
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write(f"pid {os.getpid()} on here\n")
        held.flush()
        with pytest.raises(BatchBusy, match=f"pid {os.getpid()}"):
            run_batch([str(inputs / "b")], out, task="decode", progress=False)
        assert main(["batch", str(inputs / "b"), "-o", str(out), "--task", "decode"]) == 1
        assert "another batch is writing here" in capsys.readouterr().err
        assert not (out / MANIFEST).exists()
    assert run_batch([str(inputs / "b")], out, task="decode", workers=1, progress=False).ok == 3  # released


def test_prior_build_on_an_engine_matches_the_serial_build(tmp_path):
    from videomocap.prior.model import MotionPrior

    clips = tmp_path / "clips"
    for subject in ("07", "08"):
        (clips / subject).mkdir(parents=True)
        shutil.copy(DEMO_ASF, clips / subject / f"{subject}.asf.gz")
        for trial in ("01", "02"):
            shutil.copy(DEMO_AMC, clips / subject / f"{subject}_{trial}.amc.gz")
    serial, pooled = tmp_path / "serial.npz", tmp_path / "pooled.npz"
    assert main(["prior", "build", str(clips), "-o", str(serial), "--split", "all"]) == 0
    assert main(["prior", "build", str(clips), "-o", str(pooled), "--split", "all", "--engine", "local",
                 "--workers", "2"]) == 0
    a, b = MotionPrior.load(serial), MotionPrior.load(pooled)
    with np.load(serial) as left, np.load(pooled) as right:
        assert sorted(left.files) == sorted(right.files)
        for key in left.files:
            if left[key].dtype.kind in "fc":
                np.testing.assert_allclose(left[key], right[key], rtol=1e-9, atol=1e-12)
            else:
                assert np.array_equal(left[key], right[key]), key
    assert type(a) is type(b)
    sidecar = json.loads(pooled.with_suffix(".json").read_text())
    assert sidecar["selection"]["subjects"] == ["07", "08"]
