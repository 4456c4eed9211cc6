"""Batch runs on a real Ray: the same batch as the local engine (same bytes), a Ray worker
killed mid-item, SIGINT of a driver joined to the cluster then a rerun, prior statistics.

Ray comes from the ``[ray]`` extra. The module starts a local Ray with 2 CPUs through the
engine (``RayEngine(2)``), or joins the cluster at ``$RAY_ADDRESS`` when set (``.ci/run`` may
``ray start --head --num-cpus 2`` first). Without Ray installed it skips, except under
``CI=true``, where that is a failure.
"""

from __future__ import annotations

import os
import shutil
import threading
import time

import numpy as np
import pytest
from test_batch import (
    DEMO_AMC,
    DEMO_ASF,
    GOOD,
    MANIFEST,
    check_resumed,
    expected_digest,
    noise_videos,
    read_manifest,
    render_inputs,
    sigint_then_rerun,
)

from videomocap.batch import run_batch, sum_statistics

if os.environ.get("CI", "").lower() == "true":
    import ray  # CI installs the [ray] extra: its absence is a failure there
else:
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'videomocap[ray]')")

from videomocap.engines.ray_engine import RayEngine  # noqa: E402


@pytest.fixture(scope="module")
def engine():
    engine = RayEngine(2, os.environ.get("RAY_ADDRESS") or None)
    yield engine
    engine.close()
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return render_inputs(tmp_path_factory.mktemp("ray_inputs"))


def outputs_of(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*.frames.json"))}


def test_ray_batch_gives_the_local_engines_bytes_and_errors(engine, inputs, tmp_path):
    specs = [str(inputs), str(inputs / "gone.mp4")]
    on_ray = run_batch(specs, tmp_path / "ray", task="decode", engine=engine, progress=False)
    local = run_batch(specs, tmp_path / "local", task="decode", engine="local", workers=2, progress=False)
    assert (on_ray.ok, on_ray.failed) == (local.ok, local.failed) == (6, 2)
    assert on_ray.engine["engine"] == "ray" and on_ray.engine["workers"] == 2
    ray_records = {r["input"]: r for r in read_manifest(tmp_path / "ray" / MANIFEST)}
    local_records = {r["input"]: r for r in read_manifest(tmp_path / "local" / MANIFEST)}
    assert ray_records.keys() == local_records.keys() and len(ray_records) == 8
    for key, record in ray_records.items():
        other = local_records[key]
        assert (record["status"], record["error"], record.get("outputs")) == \
            (other["status"], other["error"], other.get("outputs"))
        assert record.get("engine", "ray") == "ray"
    assert "corrupt or truncated" in ray_records[str(inputs / "a" / "broken.mp4")]["error"]
    assert "no such file" in ray_records[str(inputs / "gone.mp4")]["error"]
    ray_outputs = outputs_of(tmp_path / "ray")
    assert len(ray_outputs) == len(GOOD) and ray_outputs == outputs_of(tmp_path / "local")
    for relative in GOOD:
        name = f"{relative.rsplit('.', 1)[0] if '.' in relative else relative}.frames.json"
        assert expected_digest(inputs / relative)[1] in ray_outputs[name].decode()


def test_capture_batch_on_ray_gives_the_local_engines_bytes_colour_and_depth(engine, inputs, tmp_path):
    from videomocap.skeleton import load_amc, load_asf

    # a colour video (the shipped keypoint model), a depth sequence, a corrupt video
    specs = [str(inputs / "a" / "clip0.mp4"), str(inputs / "depth5"), str(inputs / "a" / "broken.mp4")]
    on_ray = run_batch(specs, tmp_path / "ray", task="capture", engine=engine, progress=False)
    local = run_batch(specs, tmp_path / "local", task="capture", workers=2, progress=False)
    assert (on_ray.ok, on_ray.failed) == (local.ok, local.failed) == (2, 1)
    records = {r["input"]: r for r in read_manifest(tmp_path / "ray" / MANIFEST)}
    bad = records[specs[2]]
    assert bad["status"] == "failed" and "SourceError" in bad["error"] and "broken.mp4" in bad["error"]
    for spec, stem in ((specs[0], "a/clip0"), (specs[1], "depth5")):
        good = records[spec]
        assert good["status"] == "ok" and good["frames"] == 5 and 0 < good["fitted_fraction"] <= 1, good
        assert sorted(good["outputs"]) == ["amc", "asf", "joints"] and "prior_sha256" in good["versions"]
        assert "keypoints.onnx_sha256" in good["versions"]
        for suffix in (".amc", ".asf", ".joints.json"):
            name = stem + suffix
            assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name
        motion = load_amc(tmp_path / "ray" / f"{stem}.amc", load_asf(tmp_path / "ray" / f"{stem}.asf"))
        assert 1 <= motion.n_frames <= 5 and np.isfinite(motion.dofs).all()
    assert records[specs[0]]["worker"]["models_loaded"] == 1  # the keypoint model, in that worker


def test_a_ray_worker_killed_mid_item_loses_and_duplicates_nothing(engine, tmp_path):
    import psutil

    videos = noise_videos(tmp_path / "noise", 6)
    killed: list[int] = []
    done = threading.Event()

    def kill_a_busy_worker():
        # Ray titles a worker process "ray::videomocap_item" while it runs an item
        while not done.is_set() and not killed:
            for process in psutil.process_iter(["cmdline"]):
                if (process.info["cmdline"] or [""])[0].startswith("ray::videomocap_item"):
                    process.kill()
                    killed.append(process.pid)
                    break
            time.sleep(0.005)

    watcher = threading.Thread(target=kill_a_busy_worker)
    watcher.start()
    try:
        summary = run_batch([str(tmp_path / "noise")], tmp_path / "out", task="decode", engine=engine,
                            progress=False)
    finally:
        done.set()
        watcher.join()
    assert killed, "no busy Ray worker was found to kill"
    assert summary.ok == 6 and summary.failed == 0
    records = read_manifest(tmp_path / "out" / MANIFEST)
    assert sorted(r["input"] for r in records) == sorted(str(v) for v in videos)  # each once
    retried = [r for r in records if r["attempts"] > 1]
    assert len(retried) == 1 and retried[0]["worker"]["pid"] != killed[0]
    for video in videos:
        path = tmp_path / "out" / f"{video.stem}.frames.json"
        assert expected_digest(video)[1] in path.read_text()


def test_sigint_of_a_driver_on_the_cluster_then_rerun(engine, tmp_path):
    videos = noise_videos(tmp_path / "noise", 16, frames=300)  # as test_batch's: longer than the SIGINT's way
    address = ray.get_runtime_context().gcs_address
    out = tmp_path / "out"
    first, second = sigint_then_rerun(tmp_path / "noise", out, ["--engine", "ray", "--address", address,
                                                                "--workers", "1"])
    check_resumed(videos, out, first, second)
    assert {r["engine"] for r in second if r["status"] == "ok"} == {"ray"}


def test_prior_statistics_on_ray_are_bitwise_those_of_the_local_engine(engine):
    from videomocap.prior.build import Clip

    clips = [Clip(DEMO_AMC, DEMO_ASF, 120.0, subject) for subject in ("07", "08", "07")]
    on_ray, failures = sum_statistics(clips, engine=engine, progress=False)
    local, _ = sum_statistics(clips, engine="local", workers=2, progress=False)
    assert not failures and list(on_ray) == list(local) == ["07", "08"]
    for subject in local:
        for name in ("sum_x", "sum_xx", "sum_aa"):
            assert np.array_equal(getattr(on_ray[subject], name), getattr(local[subject], name))
        assert on_ray[subject].clips == local[subject].clips


def test_models_load_once_per_ray_worker(engine, tmp_path):
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(DEMO_ASF, clips / "07.asf.gz")
    for k in range(6):
        shutil.copy(DEMO_AMC, clips / f"07_{k:02d}.amc.gz")
    summary = run_batch([str(clips)], tmp_path / "out", task="export-bvh", engine=engine, progress=False)
    assert summary.ok == 6
    records = read_manifest(tmp_path / "out" / MANIFEST)
    by_worker: dict[int, list[int]] = {}
    for record in records:
        by_worker.setdefault(record["worker"]["pid"], []).append(record["worker"]["models_loaded"])
    # A Ray worker process serves many items; in each, the ASF was loaded on its first item only:
    # the worker's load count stays the same over all its items. (The count is per process, and
    # the module's Ray workers may have loaded other models for earlier tests, so it need not be 1.)
    assert sum(len(v) for v in by_worker.values()) == 6
    for loads in by_worker.values():
        assert loads[0] >= 1 and loads == [loads[0]] * len(loads)
