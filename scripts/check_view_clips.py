"""Check the viewer's JavaScript kinematics against Python's on every shared CMU clip.

    python scripts/check_view_clips.py [--data ../shared/data] [--frames 5]

Runs ``videomocap/web/motion.js`` (the page's parser and FK) under Node.js on every
``cmu/*/*.amc.gz`` with its ASF, and compares ``jointsAt(f)`` for a few frames per clip
(first, last and evenly spaced) with ``skeleton.forward_kinematics``. Needs Node.js (the page
needs none: this is a development check; the browser tests hold the page itself to the same
numbers on a few clips). Prints one JSON object; exits 1 if any joint differs by more than
1e-9 m.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from videomocap.skeleton import find_asf, forward_kinematics, load_amc, load_asf

REPO = Path(__file__).resolve().parents[1]
RUNNER = """
const fs = require("fs");
const zlib = require("zlib");
require(process.argv[2]);
const M = globalThis.VideomocapMotion;
const jobs = JSON.parse(fs.readFileSync(0, "utf8"));
const text = (path) => zlib.gunzipSync(fs.readFileSync(path)).toString("latin1");
const out = {};
for (const [asf, amc, count] of jobs) {
  const start = Date.now();
  const m = M.fromAcclaim(text(asf), text(amc), {});
  const ms = Date.now() - start;
  const frames = [...new Set(Array.from({length: count}, (_, i) =>
    Math.round((i * (m.frameCount - 1)) / Math.max(count - 1, 1))))];
  out[amc] = {frameCount: m.frameCount, ms, frames: frames.map((f) => [f, m.jointsAt(f)])};
}
process.stdout.write(JSON.stringify(out));
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--data", type=Path, default=default)
    parser.add_argument("--frames", type=int, default=5, help="frames checked per clip")
    args = parser.parse_args(argv)
    node = shutil.which("node")
    if node is None:
        raise SystemExit("needs Node.js (node) on PATH")
    clips = sorted((args.data / "cmu").glob("*/*.amc.gz"))
    if not clips:
        raise SystemExit(f"no clips under {args.data / 'cmu'}")
    jobs = [(str(find_asf(amc)), str(amc), args.frames) for amc in clips]
    with tempfile.NamedTemporaryFile("w", suffix=".js", delete=False) as runner:
        runner.write(RUNNER)
    try:
        done = subprocess.run(
            [node, runner.name, str(REPO / "videomocap" / "web" / "motion.js")],
            input=json.dumps(jobs),
            capture_output=True,
            text=True,
            check=True,
        )
    finally:
        Path(runner.name).unlink()
    results = json.loads(done.stdout)
    worst, where, checked = 0.0, None, 0
    for asf, amc, _ in jobs:
        skeleton = load_asf(asf)
        positions = forward_kinematics(skeleton, load_amc(amc, skeleton).dofs)
        result = results[amc]
        if result["frameCount"] != positions.shape[0]:
            raise SystemExit(f"{amc}: JS has {result['frameCount']} frames, Python {positions.shape[0]}")
        for f, joints in result["frames"]:
            for j, name in enumerate(skeleton.names):
                error = float(np.abs(np.asarray(joints[name]) - positions[f, j]).max())
                checked += 1
                if error > worst:
                    worst, where = error, f"{Path(amc).name} frame {f} {name}"
    ms = [r["ms"] for r in results.values()]
    print(
        json.dumps(
            {
                "clips": len(clips),
                "joints_checked": checked,
                "max_abs_error_m": worst,
                "worst": where,
                "node_parse_fk_ms_median": float(np.median(ms)),
                "node_parse_fk_ms_max": max(ms),
            }
        )
    )
    return 0 if worst <= 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
