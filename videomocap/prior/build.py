"""Building a prior from a folder of ASF/AMC clips: list the clips, map ``file_statistics``, sum.

``list_clips(folder, split)`` reads ``manifest.tsv`` when there is one (its ``split`` column;
the shipped prior uses ``train`` only) or else takes every ``*.amc[.gz]`` under the folder,
each with the ASF beside it. ``file_statistics`` is the per-clip unit (pure, picklable
arguments), so an engine such as Ray or Dask can map it over 2,500 clips; the sums are tiny
(``F x F``), so reducing is free and memory stays flat whatever the number of clips.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from videomocap.atomic import write_text_atomic
from videomocap.prior.model import CMU_JOINTS, MotionPrior, PriorStatistics, clip_statistics
from videomocap.skeleton import default_fps, find_asf, load_amc, load_asf


@dataclass(frozen=True)
class Clip:
    """One clip to read: its AMC, the ASF of its subject, its frame rate and subject id."""

    amc: Path
    asf: Path
    fps: float
    subject: str

    @property
    def name(self) -> str:
        return self.amc.name.split(".amc")[0]


def list_clips(folder: str | Path, split: str | None = "train") -> list[Clip]:
    """The clips of ``folder`` (sorted by path), only those of ``split`` when a manifest says.

    ``split=None`` takes every clip. Raises ``FileNotFoundError`` if there are none.
    """
    folder = Path(folder)
    manifest = folder / "manifest.tsv"
    clips = []
    if manifest.exists():
        with open(manifest, newline="") as handle:
            for row in csv.DictReader(handle, delimiter="\t"):
                path = row["path"]
                if ".amc" not in path or (split is not None and row.get("split") != split):
                    continue
                amc = folder / path
                fps = float(row["fps"]) if row.get("fps") else default_fps(amc)
                clips.append(Clip(amc, find_asf(amc), fps, row.get("subject") or amc.parent.name))
    else:
        for amc in sorted([*folder.rglob("*.amc"), *folder.rglob("*.amc.gz")]):
            clips.append(Clip(amc, find_asf(amc), default_fps(amc), amc.name.split("_")[0]))
    clips.sort(key=lambda clip: str(clip.amc))
    if not clips:
        raise FileNotFoundError(f"no AMC clips{f' of split {split!r}' if split else ''} in {folder}")
    return clips


def file_statistics(clip: Clip, joints: tuple[str, ...] = tuple(CMU_JOINTS)) -> PriorStatistics:
    """Read one clip and return its ``PriorStatistics`` (the map step of a build)."""
    skeleton = load_asf(clip.asf)
    motion = load_amc(clip.amc, skeleton, clip.fps)
    return clip_statistics(motion, clip.name, joints)


def sum_statistics(
    clips: Iterable[Clip], *, progress: Callable[[Clip], None] | None = None
) -> dict[str, PriorStatistics]:
    """Per-subject sums of ``file_statistics`` over ``clips`` (sequential; one clip in memory)."""
    per_subject: dict[str, PriorStatistics] = {}
    for clip in clips:
        stats = file_statistics(clip)
        per_subject[clip.subject] = per_subject[clip.subject] + stats if clip.subject in per_subject else stats
        if progress:
            progress(clip)
    return per_subject


def build_prior(folder: str | Path, split: str | None = "train", **options) -> tuple[MotionPrior, PriorStatistics]:
    """``(prior, statistics)`` from the clips of ``folder`` (see ``list_clips``)."""
    total = sum_all(sum_statistics(list_clips(folder, split)))
    return MotionPrior.from_statistics(total, **options), total


def gaussian_nll(prior: MotionPrior, stats: PriorStatistics) -> float:
    """Mean pose NLL per frame of the frames summed in ``stats`` under ``prior`` (from sums alone)."""
    P = prior.n_pose
    pose = slice(6, 6 + P)
    n = stats.n
    mean = prior.mean
    scatter = (
        stats.sum_xx[pose, pose]
        - np.outer(stats.sum_x[pose], mean)
        - np.outer(mean, stats.sum_x[pose])
        + n * np.outer(mean, mean)
    )
    precision = (prior.basis / prior.var) @ prior.basis.T
    return float(0.5 * np.sum(precision * scatter) / n + 0.5 * np.sum(np.log(2 * np.pi * prior.var)))


def leave_one_subject_out_nll(per_subject: dict[str, PriorStatistics], **options) -> float:
    """Frame-weighted mean NLL of each subject under the prior built without it."""
    total = sum_all(per_subject)
    weighted, frames = 0.0, 0
    for stats in per_subject.values():
        prior = MotionPrior.from_statistics(total - stats, **options)
        weighted += gaussian_nll(prior, stats) * stats.n
        frames += stats.n
    return weighted / frames


def sum_all(per_subject: dict[str, PriorStatistics]) -> PriorStatistics:
    total = None
    for stats in per_subject.values():
        total = stats if total is None else total + stats
    if total is None:
        raise ValueError("no statistics to sum")
    return total


CMU_LICENCE = (
    "Built from the CMU Graphics Lab Motion Capture Database (http://mocap.cs.cmu.edu): "
    '"This data is free for use in research projects. You may include this data in commercially-sold '
    'products, but you may not resell this data directly, even in converted form." '
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)


def write_sidecar(model_path: str | Path, stats: PriorStatistics, command: str, extra: dict | None = None) -> Path:
    """Write ``NAME.json`` beside ``model_path``: clips, frames, command, sha256, licence (atomic)."""
    import json

    from videomocap.prior.model import sha256

    model_path = Path(model_path)
    sidecar = model_path.with_suffix(".json")
    info = {
        "name": model_path.stem,
        "what": "videomocap motion prior: Gaussian pose prior over 6D local bone rotations and "
        "white-acceleration dynamics in its principal coordinates (videomocap/prior/model.py)",
        "file": model_path.name,
        "sha256": sha256(model_path),
        "format": "npz, allow_pickle=False: joints (names), mean (P,), basis (P, P), var (P,), "
        "accel_var (P + 9,) at 120 fps, limit_std; P = 6 * (joints - 1)",
        "input": "features of a pose: 6D (first two columns) of each joint's local rotation "
        "C M C^T, root global; root position / leg length (videomocap/prior/features.py)",
        "command": command,
        "seed": 0,
        "frames_used": int(stats.n),
        "clips": [{"clip": name, "frames": int(frames)} for name, frames in stats.clips],
        "licence": CMU_LICENCE,
    }
    if extra:
        info.update(extra)
    write_text_atomic(sidecar, json.dumps(info, indent=1) + "\n")
    return sidecar


VAR_FLOORS = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


def build_and_save(
    folder: str | Path,
    output: str | Path,
    *,
    split: str | None = "train",
    command: str = "",
    progress: Callable[[Clip], None] | None = None,
    extra: dict | None = None,
    per_subject: dict[str, PriorStatistics] | None = None,
) -> tuple[MotionPrior, PriorStatistics, dict]:
    """Build from ``folder``, choose the variance floor by leave-one-subject-out NLL, save + sidecar.

    ``per_subject``: per-subject sums already computed elsewhere (e.g. mapped over a batch
    engine, ``videomocap.batch.sum_statistics``); else they are summed here, one clip at a time.
    Returns ``(prior, statistics, selection)`` with ``selection`` the floors tried and their
    held-out NLL (recorded in the sidecar).
    """
    if per_subject is None:
        per_subject = sum_statistics(list_clips(folder, split), progress=progress)
    total = sum_all(per_subject)
    if len(per_subject) > 1:
        scores = {floor: leave_one_subject_out_nll(per_subject, var_floor=floor) for floor in VAR_FLOORS}
        floor = min(scores, key=scores.get)
    else:
        scores, floor = {}, 1e-3
    prior = MotionPrior.from_statistics(total, var_floor=floor)
    prior.save(output)
    selection = {
        "var_floor": floor,
        "loso_nll_per_frame_by_var_floor": {f"{f:g}": round(v, 3) for f, v in scores.items()},
        "subjects": sorted(per_subject),
        "split": split,
    }
    write_sidecar(output, total, command, {"selection": selection, **(extra or {})})
    return prior, total, selection
