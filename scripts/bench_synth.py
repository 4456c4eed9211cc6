"""Synthetic-data throughput: images per second for 256 x 256 colour crops and 320 x 240
Kinect-like depth frames, through the data-set builder's own code path (render, sensor model,
encode, write, annotate), one process with one llvmpipe thread. Prints one JSON object.

    .venv/bin/python scripts/bench_synth.py [--images 200]

``cpu_s_per_image`` is process CPU time (all threads) per image: on a busy shared machine it
is the honest figure; wall time is reported beside it. ``hours_50k_each_*`` extrapolate a
50,000-image colour set plus a 50,000-image depth set from the CPU figures, on one core and on
two (two builder workers, ``--workers 2``; the work is independent per shard).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from videomocap.synth import dataset as build_synth  # noqa: E402
from videomocap.synth.render import Renderer  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--images", type=int, default=200, help="images per modality (one shard)")
    args = parser.parse_args()
    renderer = Renderer()
    result: dict = {"images_per_modality": args.images, "llvmpipe_threads": int(os.environ["LP_NUM_THREADS"]),
                    "cpu_count": os.cpu_count(), "load_average_1m_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        build_synth.build_shard(Path(tmp) / "warm", "rgb", "train", 10_000, 4, 1, renderer)  # assets, GL warm-up
        for modality, size in (("rgb", "256x256"), ("depth", "320x240")):
            wall, cpu = time.perf_counter(), time.process_time()
            build_synth.build_shard(Path(tmp) / modality, modality, "train", 0, args.images, 0, renderer)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            result[modality] = {"size": size, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
                                "cpu_s_per_image": round(cpu / args.images, 4),
                                "images_per_s_wall": round(args.images / wall, 2),
                                "images_per_s_per_core": round(args.images / cpu, 2)}
    per_image = result["rgb"]["cpu_s_per_image"] + result["depth"]["cpu_s_per_image"]
    result["hours_50k_each_1_core"] = round(50_000 * per_image / 3600, 2)
    result["hours_50k_each_2_cores"] = round(50_000 * per_image / 3600 / 2, 2)
    result["load_average_1m_end"] = os.getloadavg()[0]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
