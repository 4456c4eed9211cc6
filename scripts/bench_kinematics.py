"""Benchmark: ASF/AMC parse and write throughput and batched FK speed. Prints one JSON object.

    python scripts/bench_kinematics.py [--clip PATH] [--repeats N]

FK is timed on 10,000 frames (the clip tiled) with numpy pinned to one thread where the
environment allows it; best of ``--repeats`` runs, with the load average recorded, since other
jobs share this machine.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from videomocap import acclaim  # noqa: E402
from videomocap.bvh import write_bvh  # noqa: E402
from videomocap.skeleton import forward_kinematics, global_rotations, load_amc, load_asf  # noqa: E402

DATA = Path(os.environ.get("VIDEOMOCAP_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def best(func, repeats: int) -> float:
    """Best wall time of ``repeats`` runs (seconds)."""
    return best_both(func, repeats)[0]


def best_both(func, repeats: int) -> tuple[float, float]:
    """Best wall time and best process CPU time of ``repeats`` runs: on a shared machine the CPU
    time is what one core would take unloaded; the wall time is what a user waits."""
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        func()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return min(walls), min(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--clip", type=Path, default=DATA / "cmu" / "14" / "14_02.amc.gz", help="a long CMU clip")
    parser.add_argument("--asf", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    asf_path = args.asf or args.clip.parent / f"{args.clip.name.split('_')[0]}.asf.gz"
    skeleton = load_asf(asf_path)
    parse_s = best(lambda: acclaim.read_amc(args.clip), max(1, args.repeats // 2))
    amc = acclaim.read_amc(args.clip)
    motion = load_amc(args.clip, skeleton)
    with tempfile.TemporaryDirectory() as tmp:
        write_s = best(lambda: acclaim.write_amc(Path(tmp) / "x.amc", amc), max(1, args.repeats // 2))
        bvh_s = best(lambda: write_bvh(Path(tmp) / "x.bvh", motion), max(1, args.repeats // 2))
    dofs = np.resize(motion.dofs, (10_000, skeleton.n_dofs))
    forward_kinematics(skeleton, dofs[:10])  # warm caches
    fk_s, fk_cpu_s = best_both(lambda: forward_kinematics(skeleton, dofs), args.repeats)
    rot_s = best(lambda: global_rotations(skeleton, dofs), args.repeats)
    single = dofs[:1]
    one_s = best(lambda: [forward_kinematics(skeleton, single) for _ in range(200)], 3) / 200
    print(
        json.dumps(
            {
                "clip": str(args.clip),
                "frames": amc.n_frames,
                "parse_amc_frames_per_s": round(amc.n_frames / parse_s, 1),
                "write_amc_frames_per_s": round(amc.n_frames / write_s, 1),
                "write_bvh_frames_per_s": round(motion.n_frames / bvh_s, 1),
                "fk_10000_frames_ms": round(fk_s * 1000, 2),
                "fk_10000_frames_cpu_ms": round(fk_cpu_s * 1000, 2),
                "fk_frames_per_s": round(10_000 / fk_s, 1),
                "global_rotations_10000_frames_ms": round(rot_s * 1000, 2),
                "fk_single_frame_us": round(one_s * 1e6, 1),
                "threads": os.environ.get("OMP_NUM_THREADS"),
                "load_average": [round(v, 2) for v in os.getloadavg()],
                "python": platform.python_version(),
                "numpy": np.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
