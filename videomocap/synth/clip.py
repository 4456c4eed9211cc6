"""``synthesize_clip``: one CMU clip rendered from one static camera into image files, an
``annotations.json`` (COCO keypoints + 3D, camera and frame fields), optionally an mp4 and a
depth PNG sequence with its ``intrinsics.json`` (DESIGN.md "depth sequence sidecar").

Layout of ``out_dir``: ``rgb/NNNNNN.jpg``, ``parts/NNNNNN.png`` (``PART_NAMES`` index, 255 none),
``depth/NNNNNN.png`` (uint16 millimetres, 0 none), ``intrinsics.json``, ``annotations.json``,
``rgb.mp4``; NNNNNN is the clip's frame index.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from videomocap.atomic import atomic_path, write_bytes_atomic, write_text_atomic
from videomocap.body import KEYPOINT_NAMES, PART_NAMES, Body, Shape, random_outfit
from videomocap.skeleton import Motion, load_amc, load_asf
from videomocap.synth import appearance as looks
from videomocap.synth import cameras, sample
from videomocap.synth.render import Renderer
from videomocap.synth.sensor import degrade_colour, depth_to_png16, kinect_depth

MODALITIES = ("rgb", "depth", "parts")


def write_json(path: Path, value: object) -> None:
    """Atomic JSON write (temporary file in the same folder, then rename)."""
    write_text_atomic(path, json.dumps(value))


def write_image(path: Path, image: np.ndarray, quality: int = 92) -> None:
    """Atomic image write: RGB ``(H, W, 3) uint8`` as JPEG/PNG, or ``(H, W)`` uint8/uint16 PNG."""
    path = Path(path)
    data = image[..., ::-1] if image.ndim == 3 else image
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if path.suffix == ".jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, encoded = cv2.imencode(path.suffix, np.ascontiguousarray(data), params)
    if not ok:
        raise OSError(f"cannot encode {path}")
    write_bytes_atomic(path, encoded.tobytes())


def clip_camera(rng: np.random.Generator, body: Body, motion: Motion, frames: np.ndarray, kind: str,
                width: int, height: int) -> cameras.Camera:
    """A static camera of ``kind`` that keeps the whole clip in view: placed by the sampler,
    then moved back along its viewing ray until every frame's keypoints fit the image."""
    landmarks = body.landmarks(motion.dofs[frames])  # (T, 24, 3)
    centre = landmarks.reshape(-1, 3).mean(axis=0)
    camera = cameras.SAMPLERS[kind](rng, centre, width=width, height=height)
    points = landmarks.reshape(-1, 3)
    for _ in range(60):
        pc = camera.to_camera(points)
        px = camera.project(pc)
        margin = 0.03 * width
        if (pc[:, 2] > 0.3).all() and (px[:, 0] > margin).all() and (px[:, 0] < width - margin).all() \
                and (px[:, 1] > margin).all() and (px[:, 1] < height - margin).all():
            break
        forward = camera.rotation[2]
        position = camera.position - forward * 0.25
        camera = cameras.Camera(width, height, camera.fx, camera.fy, camera.cx, camera.cy, camera.rotation,
                                -camera.rotation @ position, kind=kind)
    return camera


def synthesize_clip(asf: str | Path, amc: str | Path, out_dir: str | Path, *, modalities: tuple[str, ...] = ("rgb",),
                    every: int = 1, seed: int = 0, video: bool = False, width: int = 640, height: int = 480,
                    fps: float | None = None, max_frames: int | None = None, renderer: Renderer | None = None,
                    occluder: bool = False, start: int = 0) -> Path:
    """Render the clip ``amc`` of skeleton ``asf`` (every ``every``-th frame) into ``out_dir``
    and return the path of its ``annotations.json``, from frame ``start`` on (at most ``max_frames``
    frames). One random body (shape, outfit, light) and
    one static camera per clip, drawn from ``seed``: a webcam for colour, a Kinect (320 x 240
    depth, the same pose for colour) when depth is asked for; colour then keeps the depth
    camera's 4:3 field of view at ``width`` (its height is ``width * 3 / 4``). ``occluder``: the
    depth scene also has a box or a pillar between the camera and the person
    (``sample.occluder_triangles``; its joints then count as occluded). Raises ``ValueError`` for an
    unknown modality, ``FormatError`` for a bad ASF/AMC."""
    unknown = set(modalities) - set(MODALITIES)
    if unknown or not modalities:
        raise ValueError(f"modalities must be among {MODALITIES}, got {modalities}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    skeleton = load_asf(asf)
    motion = load_amc(amc, skeleton, fps=fps).grounded()
    frames = np.arange(max(0, int(start)), motion.n_frames, max(1, int(every)))
    if max_frames is not None:
        frames = frames[:max_frames]
    shape = Shape.random(rng)
    hair, clothes = random_outfit(rng, shape)
    body = Body.from_skeleton(skeleton, shape, hair=hair, clothes=clothes)
    look = looks.random_appearance(rng)
    renderer = renderer or Renderer()
    renderer.set_body(body)
    depth_on = "depth" in modalities
    if depth_on:
        depth_camera = clip_camera(rng, body, motion, frames, "kinect", 320, 240)
        scale = width / 320.0
        camera = cameras.Camera(width, int(round(240 * scale)), depth_camera.fx * scale, depth_camera.fy * scale,
                                (depth_camera.cx + 0.5) * scale - 0.5, (depth_camera.cy + 0.5) * scale - 0.5,
                                depth_camera.rotation, depth_camera.translation, kind="kinect_rgb")
    else:
        camera = clip_camera(rng, body, motion, frames, "webcam", width, height)
    background = looks.random_background(rng, camera.width, camera.height)
    scene = None
    for folder in modalities:
        (out / folder).mkdir(exist_ok=True)
    images, annotations, video_frames = [], [], []
    colour_on = "rgb" in modalities or "parts" in modalities
    for frame in frames:
        dofs = motion.dofs[frame]
        transforms = body.bone_transforms(dofs)
        name = f"{int(frame):06d}"
        if colour_on:
            result = renderer.render(camera, transforms, look, colour=True, parts=True)
            truth = sample.truth(body, dofs, camera)
            vis = sample.visibility(truth, camera, result.depth)
            entry = {"id": len(images) + 1, "width": camera.width, "height": camera.height, "frame_index": int(frame),
                     "timestamp": float(frame / motion.fps), "camera": camera.to_json(), "modality": "rgb"}
            if "rgb" in modalities:
                alpha = np.isfinite(result.depth)[..., None]
                image = degrade_colour(np.where(alpha, result.colour, background), rng, jpeg=False)
                write_image(out / "rgb" / f"{name}.jpg", image)
                entry["file_name"] = f"rgb/{name}.jpg"
                if video:
                    video_frames.append(image)
            if "parts" in modalities:
                write_image(out / "parts" / f"{name}.png", result.parts)
                entry["parts_file"] = f"parts/{name}.png"
                entry.setdefault("file_name", entry["parts_file"])
            images.append(entry)
            annotations.append(
                sample.coco_annotation(len(annotations) + 1, entry["id"], truth, vis, body, result.depth))
        if depth_on:
            if scene is None:
                scene = sample.scene_triangles(rng, depth_camera, transforms[0, :, 3] * [1, 0, 1])
                if occluder:  # drawn after the room: a clip's room does not change with it
                    path = body.bone_transforms(motion.dofs[frames])[:, 0, :, 3]  # the root over the clip
                    scene = np.concatenate([scene, sample.occluder_triangles(
                        rng, depth_camera, path.mean(axis=0) * [1, 0, 1])])
            result = renderer.render(depth_camera, transforms, look, scene, colour=False, parts=True, dark=True)
            body_depth = np.where(result.parts < 254, result.depth, np.nan)
            reading = kinect_depth(result.depth, depth_camera.fx, rng, dark=result.dark)
            write_image(out / "depth" / f"{name}.png", depth_to_png16(reading))
            truth = sample.truth(body, dofs, depth_camera)
            vis = sample.visibility(truth, depth_camera, result.depth)
            entry = {"id": len(images) + 1, "width": 320, "height": 240, "frame_index": int(frame),
                     "timestamp": float(frame / motion.fps), "camera": depth_camera.to_json(), "modality": "depth",
                     "file_name": f"depth/{name}.png"}
            images.append(entry)
            annotations.append(sample.coco_annotation(len(annotations) + 1, entry["id"], truth, vis, body, body_depth))
    if depth_on:
        write_json(out / "intrinsics.json", {
            "width": 320, "height": 240, "fx": depth_camera.fx, "fy": depth_camera.fy, "cx": depth_camera.cx,
            "cy": depth_camera.cy, "depth_scale_m_per_unit": 0.001, "depth_dtype": "uint16", "invalid_value": 0,
            "fps": float(motion.fps / max(1, int(every))), "num_frames": len(frames), "mirrored": False,
            "sensor": "synthetic Kinect v1-like (videomocap.synth.sensor.kinect_depth)",
        })
    if video and video_frames:
        write_video(out / "rgb.mp4", video_frames, motion.fps / max(1, int(every)))
    document = {
        "info": {"description": "videomocap synthetic renders", "asf": str(asf), "amc": str(amc), "seed": seed,
                 "every": int(every), "fps": motion.fps, "modalities": list(modalities), "occluder": bool(occluder),
                 "shape": body.shape.__dict__, "hair": body.hair, "clothes": list(body.clothes),
                 "part_names": list(PART_NAMES)},
        "images": images, "annotations": annotations, "categories": [sample.COCO_CATEGORY],
        "keypoint_names": list(KEYPOINT_NAMES),
    }
    write_json(out / "annotations.json", document)
    return out / "annotations.json"


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """H.264 mp4 (yuv420p, browser-playable) through imageio-ffmpeg's bundled ffmpeg; atomic."""
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = imageio_ffmpeg.write_frames(str(tmp), (w - w % 2, h - h % 2), fps=max(1.0, float(fps)),
                                             codec="libx264", pix_fmt_out="yuv420p", macro_block_size=1, quality=7)
        writer.send(None)
        for frame in frames:
            writer.send(np.ascontiguousarray(frame[: h - h % 2, : w - w % 2]))
        writer.close()

