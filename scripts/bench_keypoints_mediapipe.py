"""The peer for ``scripts/bench_keypoints.py``: MediaPipe 0.10.21's pose model on the same crops.

Runs in MediaPipe's own venv (never a project dependency; STACK.md section 7):
``/work/mp-venv/bin/python scripts/bench_keypoints_mediapipe.py CROPS.npz OUT.npz``.
``CROPS.npz`` holds ``crops`` (a list of RGB uint8 arrays, object-free: ``crop_0``, ``crop_1``,
...) and ``n``; ``OUT.npz`` gets ``keypoints (n, 24, 3)`` in crop pixels (x, y, visibility;
zeros where MediaPipe finds no person, and for the points it has no landmark for), in
``videomocap.body.KEYPOINT_NAMES`` order, and ``seconds`` per image.
"""

import sys
import time

import numpy as np

# videomocap KEYPOINT_NAMES index -> MediaPipe Pose landmark index (BlazePose 33)
MP_INDEX = {0: 0, 1: 2, 2: 5, 3: 7, 4: 8, 5: 11, 6: 12, 7: 13, 8: 14, 9: 15, 10: 16, 11: 23, 12: 24,
            13: 25, 14: 26, 15: 27, 16: 28, 20: 29, 21: 30, 22: 31, 23: 32}


def main() -> int:
    import mediapipe as mp

    src, dst = sys.argv[1], sys.argv[2]
    data = np.load(src)
    n = int(data["n"])
    out = np.zeros((n, 24, 3), np.float32)
    times = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        for i in range(n):
            crop = np.ascontiguousarray(data[f"crop_{i}"])
            t = time.perf_counter()
            result = pose.process(crop)
            times.append(time.perf_counter() - t)
            if result.pose_landmarks is None:
                continue
            lm = result.pose_landmarks.landmark
            h, w = crop.shape[:2]
            for ours, theirs in MP_INDEX.items():
                # normalised x, y -> pixels (MediaPipe's 0..1 spans the image edges)
                out[i, ours] = (lm[theirs].x * w - 0.5, lm[theirs].y * h - 0.5, lm[theirs].visibility)
    np.savez(dst, keypoints=out, seconds=np.array(times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
