"""What ``videomocap info`` prints: a summary of an ASF, AMC or BVH file, as a plain dict."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from videomocap import acclaim
from videomocap.errors import FormatError


def _kind(path: Path) -> str:
    name = path.name.lower()
    for kind in ("asf", "amc", "bvh"):
        if name.endswith(f".{kind}") or name.endswith(f".{kind}.gz"):
            return kind
    raise FormatError(path, None, "unknown file type: expected .asf, .amc or .bvh (optionally .gz)")


def _box(positions: np.ndarray, unit: str = "m") -> dict:
    low, high = positions.reshape(-1, 3).min(axis=0), positions.reshape(-1, 3).max(axis=0)
    return {f"min_{unit}": [round(float(v), 3) for v in low], f"max_{unit}": [round(float(v), 3) for v in high]}


def describe_file(path: str | Path, *, asf: str | Path | None = None, fps: float | None = None) -> dict:
    """A summary dict of one file (bones, dofs, frames, duration, height, bounding box in metres).

    AMC files need a skeleton: ``asf`` or the ASF beside the AMC (``skeleton.find_asf``).
    """
    from videomocap.skeleton import Skeleton, find_asf, load_amc, load_asf

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    kind = _kind(path)
    info: dict = {"file": str(path), "type": kind}
    if kind == "asf":
        parsed = acclaim.read_asf(path)
        skeleton = Skeleton.from_asf(parsed)
        info.update(
            name=parsed.name,
            version=parsed.version,
            bones=skeleton.n_joints - 1,
            dofs=skeleton.n_dofs,
            length_unit_m=round(skeleton.unit_m, 6),
            angle_unit="deg" if parsed.degrees else "rad",
            height_m=round(skeleton.height(), 3),
            root_order=" ".join(parsed.root.order),
        )
    elif kind == "amc":
        skeleton_path = Path(asf) if asf else find_asf(path)
        skeleton = load_asf(skeleton_path)
        motion = load_amc(path, skeleton, fps)
        positions = motion.positions()
        heights = positions[..., 1].max(axis=1) - positions[..., 1].min(axis=1)
        info.update(
            skeleton=str(skeleton_path),
            bones=skeleton.n_joints - 1,
            dofs=skeleton.n_dofs,
            frames=motion.n_frames,
            fps=motion.fps,
            duration_s=round(motion.duration, 3),
            height_m=round(skeleton.height(), 3),
            max_pose_height_m=round(float(heights.max()), 3),
            bounding_box=_box(positions),
            path_length_m=round(float(np.linalg.norm(np.diff(positions[:, 0, [0, 2]], axis=0), axis=1).sum()), 3),
        )
    else:
        from videomocap.bvh import read_bvh

        parsed_bvh = read_bvh(path)
        positions = parsed_bvh.positions()
        info.update(
            joints=len(parsed_bvh.names),
            channels=int(sum(len(c) for c in parsed_bvh.channels)),
            frames=int(parsed_bvh.values.shape[0]),
            fps=round(parsed_bvh.fps, 6),
            duration_s=round(parsed_bvh.values.shape[0] * parsed_bvh.frame_time, 3),
            bounding_box=_box(positions, "file_units"),
        )
    return info
