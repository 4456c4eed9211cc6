"""Check our BVH export in Blender's own importer (Blender 3.4 from Debian, headless).

    python scripts/check_bvh_blender.py [--amc CLIP] [--frames 1,100,300]

Exports the clip with ``write_bvh`` (centimetres), imports it with
``bpy.ops.import_anim.bvh(global_scale=0.01)``, reads every pose bone's head in world space at
a few frames and compares it with our FK (Blender is Z-up: CMU's (x, y, z) is (x, -z, y)).
Prints one JSON object; needs ``apt-get install blender`` (not a project dependency).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from videomocap.bvh import write_bvh
from videomocap.skeleton import find_asf, load_amc, load_asf

DATA = Path(os.environ.get("VIDEOMOCAP_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))

INSIDE_BLENDER = r"""
import builtins, json, sys
_open = builtins.open
def _open_without_u(file, mode="r", *args, **kwargs):  # Blender 3.4's importer opens with 'rU'
    return _open(file, mode.replace("U", ""), *args, **kwargs)
builtins.open = _open_without_u
import bpy
path, frames_arg, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.import_anim.bvh(filepath=path, global_scale=0.01, frame_start=1, use_fps_scale=False,
                        update_scene_duration=True)
ob = bpy.context.selected_objects[0]
scene = bpy.context.scene
result = {}
for f in [int(v) for v in frames_arg.split(",")]:
    scene.frame_set(f)
    result[f] = {b.name: list(ob.matrix_world @ b.head) for b in ob.pose.bones}
builtins.open = _open
with open(out, "w") as handle:
    json.dump(result, handle)
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--amc", type=Path, default=DATA / "cmu" / "16" / "16_15.amc.gz")
    parser.add_argument("--frames", default="1,50,100,200")
    args = parser.parse_args()
    blender = shutil.which("blender")
    if not blender:
        raise SystemExit("blender not found: apt-get install -y blender")
    motion = load_amc(args.amc, load_asf(find_asf(args.amc)))
    skeleton = motion.skeleton
    positions = motion.positions()
    with tempfile.TemporaryDirectory() as tmp:
        bvh, script, out = Path(tmp) / "clip.bvh", Path(tmp) / "check.py", Path(tmp) / "out.json"
        write_bvh(bvh, motion, scale=100.0)
        script.write_text(INSIDE_BLENDER)
        subprocess.run(
            [blender, "-b", "--factory-startup", "--python", str(script), "--", str(bvh), args.frames, str(out)],
            check=True, capture_output=True, text=True, timeout=600,
        )
        heads = json.loads(out.read_text())
    errors = []
    for frame, bones in heads.items():
        t = int(frame) - 1
        for name, (x, y, z) in bones.items():
            j = skeleton.index(name)
            start = positions[t, max(skeleton.parents[j], 0)]  # a BVH joint sits at its bone's start
            errors.append(np.linalg.norm(np.array([x, z, -y]) - start))
    print(json.dumps({
        "clip": str(args.amc), "frames": args.frames, "bones_compared": len(errors),
        "max_error_m": float(np.max(errors)), "mean_error_m": float(np.mean(errors)),
        "blender": subprocess.run([blender, "--version"], capture_output=True, text=True).stdout.splitlines()[0],
    }))


if __name__ == "__main__":
    main()
