"""The per-item functions the batch commands map: ``func(item, options) -> dict``.

Per-input tasks (``videomocap batch``) get ``item = {"input": PATH, "outputs": {NAME: PATH}}``:
they read the input as a stream of frames (memory flat whatever its length), write each output
they were given atomically, and return ``frames``, ``fps``, ``fitted_fraction`` (or None),
``timings`` (seconds per stage) and ``outputs`` (``{NAME: PATH}`` written). They must be
deterministic: the same input and options give the same bytes in any worker.

- ``capture_item``: the capture pipeline (``videomocap.capture``) on one input.
- ``decode_item``: decode every frame and write a digest (``.frames.json``): the decode stage
  alone, a stand-in for capture and the measure of decoding in ``scripts/bench_batch.py``.
- ``export_bvh_item``: an AMC (ASF beside it) to BVH.

Per-clip and per-shard tasks: ``prior_statistics_item`` (``item`` a ``videomocap.prior.build.Clip``
as a dict; returns its ``PriorStatistics``), ``synth_clip_item`` (one clip rendered by
``videomocap.synth.clip.synthesize_clip``, a renderer per worker).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

from videomocap.atomic import write_text_atomic
from videomocap.engines import worker_cache


def write_json(path: str | os.PathLike, value: Any) -> Path:
    """``value`` as compact, key-sorted JSON through a temporary file and a rename."""
    path = Path(path)
    write_text_atomic(path, json.dumps(value, sort_keys=True, separators=(",", ":")) + "\n")
    return path


def decode_item(item: dict, options: dict) -> dict:
    """Decode ``item["input"]`` frame by frame (colour and/or depth) and write, to
    ``item["outputs"]["frames"]``, its frame count, size, fps and the sha256 of every frame's
    pixels. Raises ``SourceError`` for an input that cannot be opened or read."""
    import numpy as np

    from videomocap.sources import open_source

    start = time.perf_counter()
    digest = hashlib.sha256()
    frames = 0
    width = height = 0
    with open_source(item["input"]) as source:
        fps = source.fps
        for frame in source:  # one frame in memory at a time
            for image in (frame.color, frame.depth):
                if image is not None:
                    digest.update(np.ascontiguousarray(image).tobytes())
            width, height = frame.size
            frames += 1
    decode_s = time.perf_counter() - start
    if frames == 0:
        from videomocap.errors import SourceError

        raise SourceError(f"{item['input']}: no frame decoded")
    out = item["outputs"]["frames"]
    write_json(out, {"input": Path(item["input"]).name, "frames": frames, "fps": fps, "width": width,
                     "height": height, "pixels_sha256": digest.hexdigest()})
    return {"frames": frames, "fps": fps, "fitted_fraction": None, "timings": {"decode_s": decode_s},
            "outputs": {"frames": out}}


def export_bvh_item(item: dict, options: dict) -> dict:
    """``item["input"]`` (an AMC, the ASF beside it or ``options["asf"]``) to
    ``item["outputs"]["bvh"]`` at ``options["scale"]`` BVH units per metre (default 100)."""
    from videomocap.bvh import write_bvh
    from videomocap.skeleton import find_asf, load_amc, load_asf

    start = time.perf_counter()
    asf = options.get("asf") or find_asf(item["input"])
    skeleton = worker_cache(("asf", str(asf)), lambda: load_asf(asf))
    motion = load_amc(item["input"], skeleton, options.get("fps"))
    read_s = time.perf_counter() - start
    out = item["outputs"]["bvh"]
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    write_bvh(out, motion, scale=float(options.get("scale", 100.0)))
    return {"frames": motion.n_frames, "fps": motion.fps, "fitted_fraction": None,
            "timings": {"read_s": read_s, "write_s": time.perf_counter() - start - read_s},
            "outputs": {"bvh": out}}


def prior_statistics_item(item: dict, options: dict) -> dict:
    """The ``PriorStatistics`` of one clip: ``item`` has ``amc``, ``asf``, ``fps``, ``subject``
    (a ``videomocap.prior.build.Clip``); ``options["joints"]`` picks the joints (default CMU's).
    Returns ``{"subject", "statistics", "frames", "timings"}``."""
    from videomocap.prior.build import Clip, file_statistics

    start = time.perf_counter()
    clip = Clip(Path(item["amc"]), Path(item["asf"]), float(item["fps"]), str(item["subject"]))
    joints = options.get("joints")
    stats = file_statistics(clip, tuple(joints)) if joints else file_statistics(clip)
    return {"subject": clip.subject, "statistics": stats, "frames": stats.n,
            "timings": {"statistics_s": time.perf_counter() - start}}


def synth_clip_item(item: dict, options: dict) -> dict:
    """Render one clip with ``synthesize_clip(item["asf"], item["amc"], item["output"],
    **options)`` (``options``: its keyword arguments; ``item["seed"]`` overrides the seed), one
    ``Renderer`` per worker. Returns the annotation path and the number of images."""
    from videomocap.synth.clip import synthesize_clip
    from videomocap.synth.render import Renderer

    start = time.perf_counter()
    renderer = worker_cache("synth.renderer", Renderer)
    kwargs = dict(options)
    if "seed" in item:
        kwargs["seed"] = int(item["seed"])
    if "modalities" in kwargs:
        kwargs["modalities"] = tuple(kwargs["modalities"])
    path = synthesize_clip(item["asf"], item["amc"], item["output"], renderer=renderer, **kwargs)
    images = len(json.loads(Path(path).read_text())["images"])
    return {"frames": images, "outputs": {"annotations": str(path)},
            "timings": {"render_s": time.perf_counter() - start}}


def decode_versions(options: dict) -> dict:
    """What decides ``decode_item``'s output: OpenCV's version (its FFmpeg decodes)."""
    import cv2

    return {"opencv": cv2.__version__}


def keypoints_for(template: str, input_path: str | os.PathLike) -> str:
    """A per-input keypoints file from ``template``: ``{dir}`` (the input's folder), ``{name}``
    (its file name) and ``{stem}`` (without its last extension, as the outputs) are replaced, and a relative result is
    taken from the input's folder: ``"{stem}.keypoints.json"``, ``"{dir}/annotations.json"``."""
    path = Path(input_path)
    stem = path.name.rsplit(".", 1)[0] if "." in path.name else path.name  # as the outputs' stems
    text = template.format(dir=str(path.parent), name=path.name, stem=stem)
    return str(path.parent / text) if not Path(text).is_absolute() else text


def capture_item(item: dict, options: dict) -> dict:
    """The capture pipeline (``videomocap.capture.capture``; depth inputs go to
    ``capture_depth``) on one input, writing ``amc``, ``asf``, ``joints`` and, with the
    ``overlay`` option, ``overlay``. ``options``: ``height_m``, ``fov_deg``, ``intrinsics``,
    ``no_prior``, ``overlay``, ``fps`` (image sequences), ``keypoints_in`` (a template for
    keypoints given per input instead of the keypoint model, see ``keypoints_for``)."""
    from videomocap import capture

    outputs = item["outputs"]
    kwargs = {k: options[k] for k in ("height_m", "fov_deg", "intrinsics") if options.get(k) is not None}
    if options.get("keypoints_in"):
        kwargs["keypoints_in"] = keypoints_for(str(options["keypoints_in"]), item["input"])
    elif not capture.is_depth_input(item["input"]):
        kwargs["detector"] = _tracked_detector()
    if options.get("fps") is not None and Path(item["input"]).is_dir():
        kwargs["fps"] = float(options["fps"])
    summary = capture.capture(item["input"], outputs["amc"], asf=outputs["asf"], joints=outputs["joints"],
                              overlay=outputs.get("overlay") if options.get("overlay") else None,
                              use_prior=not options.get("no_prior", False), progress=False, **kwargs)
    if isinstance(summary, dict):  # capture_depth's summary
        written = {k: summary[k] for k in outputs if summary.get(k)}
        counts = {"fitted": int(summary["fitted"]), "amc_frames": summary.get("amc_frames")}
        seconds, interrupted, extra_timings = float(summary["seconds"]), bool(summary["interrupted"]), {}
    else:
        written = {k: v for k, v in summary.outputs.items() if k in outputs}
        counts = {"fitted": summary.fitted, "failures": summary.failures, "reinitialised": summary.reinitialised}
        seconds, interrupted = summary.seconds, summary.interrupted
        extra_timings = dict(getattr(summary, "timings", None) or {})
    if interrupted:
        raise RuntimeError(f"{item['input']}: the capture was interrupted")
    fps = None
    if Path(outputs["joints"]).exists():
        fps = json.loads(Path(outputs["joints"]).read_text()).get("fps")
    frames = int(summary["frames"] if isinstance(summary, dict) else summary.frames)
    timings = {"capture_s": seconds, **extra_timings}
    return {"frames": frames, "fps": fps, "fitted_fraction": counts["fitted"] / frames if frames else 0.0,
            "timings": timings, "outputs": written, "summary": counts}


def _tracked_detector():
    """The keypoint model, loaded once per worker (one ONNX Runtime thread, as every worker has
    one core), with a fresh ``PersonTracker`` per input: no state crosses from one input to the
    next, so an input's keypoints do not depend on what its worker ran before."""
    from videomocap import detection
    from videomocap.errors import SourceError

    path = Path(detection.MODEL_PATH)
    try:
        stamp = path.stat().st_mtime_ns
        model = worker_cache(("keypoint-model", str(path), stamp), lambda: detection.KeypointDetector(threads=1))
    except (OSError, ValueError) as error:
        raise SourceError(f"the keypoint model cannot be loaded ({error}); give keypoints with "
                          "--option keypoints_in=TEMPLATE") from None
    tracker = detection.PersonTracker(model)
    return lambda image: tracker.update(image)


def capture_versions(options: dict) -> dict:
    """The versions that decide a capture's output: ``videomocap.capture.versions`` (the prior's
    and the keypoint model's sha256) and the numeric libraries."""
    import numpy
    import scipy

    from videomocap import capture

    return {"numpy": numpy.__version__, "scipy": scipy.__version__, **capture.versions(options)}
