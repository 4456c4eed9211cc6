"""Cameras like the users': webcams, Kinect placements and handheld video, as pinhole models.

A ``Camera`` is intrinsics (pixels, OpenCV convention: pixel (0, 0) is the centre of the
top-left pixel, x right, y down, z forward) and a world-to-camera pose ``x_cam = R x_world + t``
(world: CMU's, Y up, metres). The samplers take a ``numpy.random.Generator`` and the point the
camera should look at, so a data set draws the same cameras for the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

WORLD_UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: ``width``, ``height`` pixels; ``fx, fy, cx, cy`` pixels; ``rotation (3, 3)``
    and ``translation (3,)`` world -> camera (metres); ``kind`` says which sampler made it."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rotation: np.ndarray
    translation: np.ndarray
    kind: str = "custom"

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def position(self) -> np.ndarray:
        """The camera centre in world coordinates ``(3,)`` metres."""
        return -self.rotation.T @ self.translation

    def view_matrix(self) -> np.ndarray:
        """``(4, 4)`` world -> camera."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` -> camera frame ``(..., 3)`` metres."""
        return points @ self.rotation.T + self.translation

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(..., 3)`` -> pixels ``(..., 2)`` (no distortion)."""
        z = points_camera[..., 2]
        return np.stack([self.fx * points_camera[..., 0] / z + self.cx,
                         self.fy * points_camera[..., 1] / z + self.cy], axis=-1)

    def cropped(self, x0: float, y0: float, size_x: float, size_y: float, width: int, height: int) -> Camera:
        """The camera whose image is the window ``[x0, x0+size_x) x [y0, y0+size_y)`` (pixel edges)
        of this one, resampled to ``width x height``: same pose, intrinsics scaled and shifted."""
        sx, sy = width / size_x, height / size_y
        return replace(self, width=int(width), height=int(height), fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5 - x0) * sx - 0.5, cy=(self.cy + 0.5 - y0) * sy - 0.5)

    def to_json(self) -> dict:
        return {
            "kind": self.kind, "width": self.width, "height": self.height,
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "K": self.K.tolist(), "R_world_to_camera": self.rotation.tolist(),
            "t_world_to_camera": self.translation.tolist(), "position_world": self.position.tolist(),
        }


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World->camera ``(R (3, 3), t (3,))`` of a camera at ``eye`` looking at ``target`` with Y up,
    rolled by ``roll`` radians about its optical axis."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, WORLD_UP)  # camera x; y = down
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    if roll:
        c, s = math.cos(roll), math.sin(roll)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ rotation
    return rotation, -rotation @ np.asarray(eye, float)


def _intrinsics(width: int, height: int, hfov: float) -> tuple[float, float, float, float]:
    fx = (width / 2.0) / math.tan(hfov / 2.0)
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


def _placed(rng: np.random.Generator, target: np.ndarray, distance: float, height: float,
            azimuth: float | None) -> np.ndarray:
    azimuth = rng.uniform(0.0, 2.0 * math.pi) if azimuth is None else azimuth
    return np.array([target[0] + distance * math.sin(azimuth), height, target[2] + distance * math.cos(azimuth)])


def webcam(rng: np.random.Generator, target: np.ndarray, width: int = 640, height: int = 480,
           azimuth: float | None = None) -> Camera:
    """A webcam on a desk or tripod: 0.5-1.5 m high, 1.5-5 m from ``target`` (the person's
    centre, world metres), 50-90 degrees horizontal field of view, aimed near the person."""
    hfov = math.radians(rng.uniform(50.0, 90.0))
    eye = _placed(rng, target, rng.uniform(1.5, 5.0), rng.uniform(0.5, 1.5), azimuth)
    aim = target + rng.normal(0.0, [0.15, 0.1, 0.15])
    rotation, translation = look_at(eye, aim, roll=rng.normal(0.0, math.radians(1.5)))
    return Camera(width, height, *_intrinsics(width, height, hfov), rotation, translation, kind="webcam")


def kinect(rng: np.random.Generator, target: np.ndarray, width: int = 320, height: int = 240,
           azimuth: float | None = None) -> Camera:
    """A Kinect v1 / Xtion placement: on a TV or tripod 0.6-1.9 m high, 1.5-4 m away, 57-59
    degrees horizontal field of view (fx ~ 290 px at 320 x 240), tilted to the person."""
    hfov = math.radians(rng.uniform(56.5, 59.0))
    eye = _placed(rng, target, rng.uniform(1.5, 4.0), rng.uniform(0.6, 1.9), azimuth)
    aim = target + rng.normal(0.0, [0.1, 0.1, 0.1])
    rotation, translation = look_at(eye, aim, roll=rng.normal(0.0, math.radians(1.0)))
    return Camera(width, height, *_intrinsics(width, height, hfov), rotation, translation, kind="kinect")


def handheld(rng: np.random.Generator, target: np.ndarray, width: int = 640, height: int = 480,
             azimuth: float | None = None) -> Camera:
    """Handheld internet video: 1.0-1.9 m high, 1-6 m away, zoomed 25-75 degrees, tilted,
    rolled up to ~15 degrees and aimed off-centre, often at part of the body."""
    hfov = math.radians(rng.uniform(25.0, 75.0))
    eye = _placed(rng, target, rng.uniform(1.0, 6.0), rng.uniform(1.0, 1.9), azimuth)
    aim = target + rng.normal(0.0, [0.3, 0.35, 0.3])
    rotation, translation = look_at(eye, aim, roll=rng.normal(0.0, math.radians(7.0)))
    return Camera(width, height, *_intrinsics(width, height, hfov), rotation, translation, kind="handheld")


SAMPLERS = {"webcam": webcam, "kinect": kinect, "handheld": handheld}


def random_camera(rng: np.random.Generator, target: np.ndarray,
                  kinds: tuple[str, ...] = ("webcam", "kinect", "handheld"),
                  **kwargs) -> Camera:
    """A camera of a random kind from ``kinds`` (equal odds)."""
    return SAMPLERS[kinds[int(rng.integers(len(kinds)))]](rng, target, **kwargs)
