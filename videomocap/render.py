"""Skeleton previews: an animation (mp4, gif) or a contact sheet (png) of joint positions.

Drawing is OpenCV on a pinhole camera that orbits or follows the performer: a ground grid at
``y = 0`` (the motion is grounded first), the skeleton's shadow on it, bones coloured by side
(left blue, right red, centre light grey). mp4 is H.264 (yuv420p) through imageio-ffmpeg's
bundled encoder so that browsers play it (OpenCV has no H.264 writer, STACK.md); gif through
Pillow. All outputs are written atomically.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from videomocap.atomic import atomic_path

VIEWS = {
    "front": (0.0, 8.0),
    "side": (90.0, 8.0),
    "back": (180.0, 8.0),
    "top": (0.0, 85.0),
    "perspective": (35.0, 18.0),
}
LEFT, RIGHT, CENTRE = (70, 130, 255), (255, 80, 70), (230, 230, 230)
BACKGROUND = (28, 30, 36)


@dataclass(frozen=True)
class Camera:
    """A pinhole looking at ``target`` from ``yaw``/``pitch`` degrees and ``distance`` metres.

    ``yaw = 0`` looks along -Z (from +Z), the CMU performer's front for most clips; Y is up.
    """

    target: np.ndarray
    yaw: float
    pitch: float
    distance: float
    width: int
    height: int
    fov_deg: float = 50.0

    @property
    def focal(self) -> float:
        return 0.5 * self.width / np.tan(np.radians(self.fov_deg) / 2)

    def world_to_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` with ``x_cam = R x_world + t`` (OpenCV camera frame: x right, y down, z forward)."""
        yaw, pitch = np.radians(self.yaw), np.radians(self.pitch)
        eye = self.target + self.distance * np.array(
            [np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)]
        )
        forward = self.target - eye
        forward /= np.linalg.norm(forward)
        up = np.array([0.0, 1.0, 0.0])
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-6:  # looking straight down
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])
        return rotation, -rotation @ eye

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(..., 3)`` world points to ``(..., 2)`` pixels and ``(...,)`` depths (metres)."""
        rotation, translation = self.world_to_camera()
        cam = points @ rotation.T + translation
        z = cam[..., 2]
        safe = np.where(z > 1e-6, z, 1e-6)
        uv = np.stack(
            [
                self.focal * cam[..., 0] / safe + (self.width - 1) / 2,
                self.focal * cam[..., 1] / safe + (self.height - 1) / 2,
            ],
            axis=-1,
        )
        return uv, z


def _side_colour(name: str) -> tuple[int, int, int]:
    if name.startswith("l") and name not in ("lowerback", "lowerneck"):
        return LEFT
    if name.startswith("r") and name != "root":
        return RIGHT
    return CENTRE


class SkeletonPainter:
    """Draws frames of ``(J, 3)`` joint positions (metres, world, grounded) for one skeleton."""

    def __init__(
        self,
        names: Sequence[str],
        parents: Sequence[int],
        positions: np.ndarray,
        *,
        view: str = "perspective",
        size: tuple[int, int] = (640, 480),
        follow: bool = True,
        fps: float = 30.0,
    ):
        if view not in VIEWS:
            raise ValueError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
        self.names, self.parents = list(names), list(parents)
        self.positions = positions
        self.width, self.height = size
        self.yaw, self.pitch = VIEWS[view]
        self.follow = follow
        self.fps = fps
        self.colours = [_side_colour(name) for name in self.names]
        extent = positions.reshape(-1, 3)
        self.body_height = max(float(np.percentile(positions[..., 1].max(axis=1), 95)), 1.0)
        centre = (extent.min(axis=0) + extent.max(axis=0)) / 2
        span = float(np.max(extent.max(axis=0)[[0, 2]] - extent.min(axis=0)[[0, 2]]))
        self.fixed_target = np.array([centre[0], self.body_height / 2, centre[2]])
        # Follow: frame the body; fixed: frame the whole path.
        self.distance = 1.9 * self.body_height + (0.0 if follow else 0.9 * span)
        roots = positions[:, 0].copy()
        if len(roots) > 1 and follow:
            # Smooth the followed point so the camera does not shake with the pelvis.
            kernel = np.ones(min(len(roots), int(fps) | 1))
            kernel /= kernel.sum()
            pad = len(kernel) // 2
            padded = np.pad(roots, ((pad, pad), (0, 0)), mode="edge")
            roots = np.stack([np.convolve(padded[:, a], kernel, mode="valid") for a in range(3)], axis=1)
        self.track = roots

    def camera(self, t: int) -> Camera:
        if self.follow:
            target = np.array([self.track[t, 0], self.body_height / 2, self.track[t, 2]])
        else:
            target = self.fixed_target
        return Camera(target, self.yaw, self.pitch, self.distance, self.width, self.height)

    def _segment(self, image, camera, a, b, colour, thickness) -> None:
        uv, z = camera.project(np.stack([a, b]))
        if np.all(z > 0.05):
            p, q = (tuple(int(round(v)) for v in uv[0]), tuple(int(round(v)) for v in uv[1]))
            cv2.line(image, p, q, colour, thickness, cv2.LINE_AA)

    def _grid(self, image, camera: Camera) -> None:
        step, half = 0.5, 6.0
        cx = np.round(camera.target[0] / step) * step
        cz = np.round(camera.target[2] / step) * step
        ticks = np.arange(-half, half + 1e-9, step)
        for offset in ticks:
            colour = (70, 74, 84) if abs(offset) > 1e-9 else (100, 104, 116)
            for axis in (0, 2):
                pts = np.zeros((25, 3))
                along = np.linspace(-half, half, 25)
                if axis == 0:
                    pts[:, 0], pts[:, 2] = cx + offset, cz + along
                else:
                    pts[:, 0], pts[:, 2] = cx + along, cz + offset
                uv, z = camera.project(pts)
                for k in range(24):
                    if z[k] > 0.1 and z[k + 1] > 0.1:
                        p = tuple(int(round(v)) for v in uv[k])
                        q = tuple(int(round(v)) for v in uv[k + 1])
                        if max(abs(p[0]), abs(p[1]), abs(q[0]), abs(q[1])) < 10**5:
                            cv2.line(image, p, q, colour, 1, cv2.LINE_AA)

    def draw(self, t: int, label: str | None = None) -> np.ndarray:
        """The frame ``t`` as ``(H, W, 3) uint8`` RGB."""
        image = np.empty((self.height, self.width, 3), np.uint8)
        image[:] = BACKGROUND
        camera = self.camera(t)
        self._grid(image, camera)
        joints = self.positions[t]
        shadow = joints.copy()
        shadow[:, 1] = 0.0
        thick = max(2, self.width // 160)
        for j, parent in enumerate(self.parents):
            if parent >= 0:
                self._segment(image, camera, shadow[parent], shadow[j], (15, 15, 18), thick + 2)
        # Far bones first so near ones draw over them.
        _, depth = camera.project(joints)
        order = sorted(range(len(self.parents)), key=lambda j: -depth[j])
        for j in order:
            parent = self.parents[j]
            if parent >= 0:
                self._segment(image, camera, joints[parent], joints[j], self.colours[j], thick)
        uv, z = camera.project(joints)
        for j in range(len(self.parents)):
            if z[j] > 0.05:
                cv2.circle(
                    image, (int(round(uv[j, 0])), int(round(uv[j, 1]))), thick + 1, (250, 250, 250), -1, cv2.LINE_AA
                )
        if label:
            cv2.putText(image, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (220, 220, 220), 1, cv2.LINE_AA)
        return image


def _frames_to_draw(n_frames: int, motion_fps: float, out_fps: float) -> np.ndarray:
    step = max(1, int(round(motion_fps / out_fps)))
    return np.arange(0, n_frames, step)


def render_positions(
    names: Sequence[str],
    parents: Sequence[int],
    positions: np.ndarray,
    fps: float,
    out: str | Path,
    *,
    view: str = "perspective",
    size: tuple[int, int] = (640, 480),
    out_fps: float = 30.0,
    follow: bool = True,
    sheet_frames: int = 12,
    progress: bool = True,
) -> Path:
    """Render ``(T, J, 3)`` joint positions (metres, Y up) to ``out`` (``.mp4``, ``.gif``, ``.png``).

    ``.png`` is a contact sheet of ``sheet_frames`` frames spread over the clip; the others are
    animations at ``out_fps`` (frames are skipped, never interpolated). Returns ``out``.
    """
    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".mp4", ".gif", ".png"):
        raise ValueError(f"render output must end in .mp4, .gif or .png, got {out.name!r}")
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[0] == 0:
        raise ValueError(f"positions must have shape (T>0, J, 3), got {positions.shape}")
    painter = SkeletonPainter(names, parents, positions, view=view, size=size, follow=follow, fps=fps)
    with atomic_path(out) as tmp:
        if kind == ".png":
            _contact_sheet(painter, positions.shape[0], fps, sheet_frames, tmp)
        else:
            frames = _frames_to_draw(positions.shape[0], fps, out_fps)
            rate = fps / max(1, int(round(fps / out_fps)))
            images = _iterate(painter, frames, fps, progress, out.name)
            if kind == ".mp4":
                write_mp4(tmp, images, size, rate)
            else:
                _write_gif(tmp, images, rate)
    return out


def _iterate(
    painter: SkeletonPainter, frames: np.ndarray, fps: float, progress: bool, name: str
) -> Iterator[np.ndarray]:
    from tqdm import tqdm

    for t in tqdm(frames, desc=f"render {name}", unit="frame", disable=not progress, leave=False):
        yield painter.draw(int(t), f"frame {t + 1}  {t / fps:6.2f} s")


def write_mp4(path: str | Path, images: Iterator[np.ndarray], size: tuple[int, int], fps: float) -> None:
    """Encode RGB ``(H, W, 3) uint8`` images to H.264 mp4 (yuv420p) with imageio-ffmpeg's ffmpeg."""
    import imageio_ffmpeg

    width, height = size
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (width, height),
        fps=fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        macro_block_size=2,
        output_params=["-movflags", "+faststart", "-f", "mp4"],
    )
    writer.send(None)
    try:
        for image in images:
            writer.send(np.ascontiguousarray(image))
    finally:
        writer.close()


def _write_gif(path: Path, images: Iterator[np.ndarray], fps: float) -> None:
    from PIL import Image

    frames = [Image.fromarray(image).quantize(colors=64, method=Image.Quantize.MEDIANCUT) for image in images]
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=int(round(1000 / fps)), loop=0)


def _contact_sheet(painter: SkeletonPainter, n_frames: int, fps: float, count: int, path: Path) -> None:
    count = max(1, min(count, n_frames))
    columns = min(4, count)
    rows = -(-count // columns)
    picks = np.linspace(0, n_frames - 1, count).round().astype(int)
    sheet = np.zeros((rows * painter.height, columns * painter.width, 3), np.uint8)
    for n, t in enumerate(picks):
        r, c = divmod(n, columns)
        sheet[r * painter.height : (r + 1) * painter.height, c * painter.width : (c + 1) * painter.width] = (
            painter.draw(int(t), f"frame {t + 1}  {t / fps:.2f} s")
        )
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6]):
        raise OSError(f"could not write {path}")


def render_motion(motion, out: str | Path, **options) -> Path:
    """Render a ``Motion`` (grounded first) with ``render_positions``; options as there."""
    grounded = motion.grounded()
    skeleton = motion.skeleton
    return render_positions(skeleton.names, skeleton.parents, grounded.positions(), motion.fps, out, **options)
