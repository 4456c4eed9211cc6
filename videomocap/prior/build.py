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
    per_subject = sum_statistics(list_clips(folder, split))
    total = None
    for stats in per_subject.values():
        total = stats if total is None else total + stats
    assert total is not None
    return MotionPrior.from_statistics(total, **options), total
