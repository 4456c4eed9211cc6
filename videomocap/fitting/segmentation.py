"""The person in a depth frame: floor plane removal, a background model, connected components.

``PersonSegmenter(intrinsics, floor_finder=...)`` is stateful (a static camera): ``segment(depth)``
returns a ``Segmentation`` (the person's pixel mask and points, the floor plane, the
world-from-camera transform). Per frame:

1. back-project valid pixels (camera frame, metres);
2. floor: a plane found once by ``floor_finder`` (RANSAC, in ``fitting.depth`` with open3d)
   among the lower points, accepted only when its normal is within 35 degrees of the camera's
   up (-y) and its inliers spread over a metre one way and half that the other (not a lone
   person's soles and shins);
   points within ``floor_tolerance`` of it are removed;
3. background: per-pixel depth of what was seen outside the tracked person (a static camera),
   updated every frame, and where the person has always been the depth of the wall planes
   found around them on their first frame; pixels within ``background_tolerance`` of it are
   removed;
4. connected components of the rest, cut at depth jumps, and the person: the human-sized
   component nearest the image centre on the first frame, then every component mostly inside a
   vertical cylinder around the tracked person.

Everything is numpy and OpenCV (its morphology, components and distance transform cost a
fraction of scipy.ndimage's); the world frame it defines is Y up (the floor normal, or the
camera's -y without a floor), X along the camera's x, Z towards the camera.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from videomocap.sources import CameraIntrinsics


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . x + offset = 0`` in the camera frame (metres); ``normal (3,)`` unit,
    pointing to the camera's side (``offset > 0``)."""

    normal: np.ndarray
    offset: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances ``(N,)`` metres of ``points (N, 3)``, positive on the camera's side."""
        return points @ self.normal + self.offset


@dataclass(frozen=True, eq=False)
class Segmentation:
    """One frame's person: ``mask (H, W) bool``; ``points (N, 3)`` camera frame metres (the mask's
    valid pixels, row-major); ``pixels (N, 2)`` their ``(u, v)``; ``floor`` or None;
    ``world_from_camera (3, 4)`` ``[R | t]`` with ``x_world = R x_camera + t``; ``found`` False
    when no person-like region was seen. ``depth``, ``intrinsics``: the image the mask belongs
    to, every ``step``-th pixel of the frame's (a large frame is segmented subsampled)."""

    mask: np.ndarray
    points: np.ndarray
    pixels: np.ndarray
    floor: Plane | None
    world_from_camera: np.ndarray
    found: bool
    depth: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None
    step: int = 1

    def full_mask(self, shape: tuple[int, int]) -> np.ndarray:
        """The mask at the frame's own size ``shape (H, W)`` (each pixel repeated ``step`` times)."""
        if self.step == 1:
            return self.mask
        return self.mask.repeat(self.step, axis=0).repeat(self.step, axis=1)[: shape[0], : shape[1]]


def pixel_rays(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """``(x/z (W,), y/z (H,))``: the normalised image coordinates of pixel columns and rows."""
    u = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    return u, v


def backproject(
    depth: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of a depth image: ``depth (H, W)`` metres (NaN = none) and an optional
    ``mask (H, W) bool`` give ``(points (N, 3) float64 metres, pixels (N, 2) int (u, v))`` for the
    valid (and masked) pixels, row-major."""
    valid = np.isfinite(depth)
    if mask is not None:
        valid &= mask
    rows, cols = np.nonzero(valid)
    z = depth[rows, cols].astype(np.float64)
    x = (cols - intrinsics.cx) / intrinsics.fx * z
    y = (rows - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=1), np.stack([cols, rows], axis=1)


def world_from_camera(floor: Plane | None) -> np.ndarray:
    """``(3, 4)`` ``[R | t]``: world Y up (the floor normal; else the camera's -y), X along the
    camera's x, Z towards the camera, origin on the floor below the camera (else at the camera)."""
    if floor is None:
        return np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0]])
    up = floor.normal / np.linalg.norm(floor.normal)
    x = np.array([1.0, 0.0, 0.0]) - up[0] * up
    x /= np.linalg.norm(x)
    z = np.cross(x, up)
    rotation = np.stack([x, up, z])
    origin = -floor.offset * up  # the camera's foot on the floor, camera frame
    return np.concatenate([rotation, (-rotation @ origin)[:, None]], axis=1)


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_SQUARE = np.ones((3, 3), np.uint8)


def dilate(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """``mask (H, W) bool`` grown by ``iterations`` 4-neighbour steps (scipy's
    ``binary_dilation`` with its default cross)."""
    return cv2.dilate(mask.view(np.uint8), _CROSS, iterations=iterations).view(bool)


def nearest_set_pixel(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of ``mask (H, W) bool``, the ``(rows (H, W), cols (H, W))`` of its nearest set
    pixel (Euclidean, OpenCV's 5x5 mask: rarely up to half a pixel further than the exact one)."""
    source = np.where(mask, 0, 1).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(source, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    rows, cols = np.nonzero(mask)
    lookup_rows = np.zeros(labels.max() + 1, np.intp)
    lookup_cols = np.zeros(labels.max() + 1, np.intp)
    lookup_rows[labels[rows, cols]] = rows
    lookup_cols[labels[rows, cols]] = cols
    return lookup_rows[labels], lookup_cols[labels]


def depth_edges(depth: np.ndarray, relative: float = 0.03, absolute: float = 0.03, neighbours: int = 4) -> np.ndarray:
    """Pixels ``(H, W) bool`` at a depth jump to a 4-neighbour (``neighbours=8``: any of the 8)
    larger than ``absolute + relative * z`` metres (or next to a missing reading), on the jump's
    far side: the near object keeps its rim."""
    z = np.where(np.isfinite(depth), depth, np.inf)
    if neighbours == 8:  # further than the nearest of the 3 x 3 around by more than the step
        nearest = cv2.erode(z.astype(np.float32), _SQUARE)
        with np.errstate(invalid="ignore", over="ignore"):
            return z > nearest * (1.0 + relative) + absolute
    if neighbours != 4:
        raise ValueError(f"neighbours must be 4 or 8, got {neighbours}")
    edge = np.zeros(depth.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        steps = (
            (np.abs(np.diff(z, axis=1)), np.s_[:, :-1], np.s_[:, 1:]),
            (np.abs(np.diff(z, axis=0)), np.s_[:-1, :], np.s_[1:, :]),
        )
    for dz, a, b in steps:
        near = np.minimum(z[a], z[b])
        jump = ~(dz <= absolute + relative * near)  # inf - inf is NaN: a jump too
        edge[a] |= jump & (z[a] >= z[b])  # mark the far side: the near object keeps its rim
        edge[b] |= jump & (z[b] > z[a])
    return edge


class BackgroundModel:
    """A static camera's background: per pixel, the depth seen outside the tracked person.

    ``update(depth, person)`` learns from pixels outside ``person`` (a further surface replaces a
    nearer one: something moved away); ``is_background(depth)`` marks pixels within
    ``tolerance + 0.01 z`` metres of a known background depth, never-seen pixels taking the
    depth of a source pixel at most ``fill_pixels`` away, else that of a wall plane seen around
    them (``walls``, set by the segmenter): the wall a person uncovers, or sees between their
    legs, is background from the start.
    """

    def __init__(self, shape: tuple[int, int], tolerance: float = 0.06, fill_pixels: float = 6.0):
        self.depth = np.full(shape, np.nan, dtype=np.float32)
        self.tolerance = float(tolerance)
        self.fill_pixels = float(fill_pixels)
        self._filled: np.ndarray | None = None  # fill values of the never-seen pixels
        self._filled_at = 0
        self.refill = 10
        self._updates = 0
        self.source = np.zeros(shape, dtype=bool)  # pixels whose depth may fill never-seen ones
        # the depth of the room's walls (planes) where they were seen around; NaN elsewhere
        self.walls: np.ndarray | None = None

    def filled(self) -> np.ndarray:
        """The background with never-seen pixels (where the person has always been) given the
        nearest seen background depth, so the surface a person uncovers is background too.
        The fill (a distance transform) is redone every ``refill`` updates; learned pixels
        show at once."""
        # redone after 1, 2, 4, 8 updates (a new background), then every ``refill``
        if self._filled is None or self._updates - self._filled_at >= min(self.refill, max(1, self._filled_at)):
            self._filled_at = self._updates
            known = np.isfinite(self.depth) & self.source
            if known.all() or not known.any():
                self._filled = np.full(self.depth.shape, np.nan, np.float32)
            else:
                rows, cols = nearest_set_pixel(known)
                grid_rows, grid_cols = np.indices(known.shape, sparse=True)
                # only a few pixels in: a far source (a side wall) says nothing about what is
                # behind the person
                near = (rows - grid_rows) ** 2 + (cols - grid_cols) ** 2 <= self.fill_pixels**2
                self._filled = np.where(near, self.depth[rows, cols], np.nan).astype(np.float32)
            if self.walls is not None:  # further in: the wall plane the person stands before
                self._filled = np.where(np.isfinite(self._filled), self._filled, self.walls)
        return np.where(np.isfinite(self.depth), self.depth, self._filled)

    def set_walls(self, walls: np.ndarray) -> None:
        """``walls (H, W)``: the depth of the room's walls (NaN where none was seen), used for the
        never-seen pixels that no seen one is near; the fill is redone with them."""
        self.walls = walls
        self._filled = None

    def is_background(self, depth: np.ndarray) -> np.ndarray:
        background = self.filled()
        with np.errstate(invalid="ignore"):
            return np.abs(depth - background) < self.tolerance + 0.01 * depth

    def update(self, depth: np.ndarray, person: np.ndarray, low: np.ndarray | None = None) -> None:
        """Learn from ``depth`` outside ``person``; ``low`` marks pixels (near the floor) whose
        depth must not fill never-seen pixels (the floor at the feet is the person's depth)."""
        seen = np.isfinite(depth) & ~person
        known = np.isfinite(self.depth)
        with np.errstate(invalid="ignore"):
            replace = seen & (~known | (depth > self.depth + self.tolerance))
            blend = seen & known & (np.abs(depth - self.depth) <= self.tolerance)
        self.depth[replace] = depth[replace]
        self.depth[blend] = 0.8 * self.depth[blend] + 0.2 * depth[blend]
        learned = replace | blend
        self.source[learned] = True if low is None else ~low[learned]
        self._updates += 1


class PersonSegmenter:
    """The tracked person in each depth frame of one static camera (see the module docstring).

    ``floor_finder(points (N, 3)) -> Plane | None`` finds a plane among camera-frame points
    (``fitting.depth.fit_plane_ransac``); None disables floor removal. ``background``: keep a
    background model. ``radius``: metres around the tracked person (horizontally) that belong
    to them. ``min_points``: the fewest pixels a person may have. ``min_floor_extent``: metres
    a floor's inliers spread across or along the view, and half that the other way (more than
    a person's feet). ``attach_*``: how the small pieces of a thin limb cut off the body are
    attached (``_attach``; ``attach_reach=0`` never).
    ``max_width``: frames wider than this are segmented (and fitted) on every ``step``-th pixel
    (640 x 480 at 320 x 240: the fitter uses a few hundred points either way); ``intrinsics``
    is then the subsampled image's.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        *,
        floor_finder: Callable[[np.ndarray], Plane | None] | None = None,
        background: bool = True,
        floor_tolerance: float = 0.04,
        radius: float = 0.75,
        min_points: int = 150,
        floor_attempts: int = 15,
        min_floor_extent: float = 1.0,
        max_width: int | None = 320,
        attach_reach: int = 6,
        attach_tolerance: float = 0.25,
        attach_min: int = 3,
        attach_passes: int = 3,
        attach_piece: float = 0.08,
    ):
        self.step = max(1, -(-intrinsics.width // max_width)) if max_width else 1
        self.frame_intrinsics = intrinsics
        if self.step > 1:  # pixel (u, v) of the subsampled image is (step u, step v) of the frame
            s = self.step
            intrinsics = CameraIntrinsics(
                -(-intrinsics.width // s),
                -(-intrinsics.height // s),
                intrinsics.fx / s,
                intrinsics.fy / s,
                intrinsics.cx / s,
                intrinsics.cy / s,
            )
        self.intrinsics = intrinsics
        self.floor_finder = floor_finder
        self.floor: Plane | None = None
        self.floor_tolerance = float(floor_tolerance)
        self.radius = float(radius)
        self.min_points = int(min_points)
        self.min_floor_extent = float(min_floor_extent)
        self.attach_reach, self.attach_tolerance = int(attach_reach), float(attach_tolerance)
        self.attach_passes, self.attach_piece = int(attach_passes), float(attach_piece)
        self.attach_min = int(attach_min)
        self._floor_attempts = int(floor_attempts) if floor_finder is not None else 0
        self.background = BackgroundModel((intrinsics.height, intrinsics.width)) if background else None
        self.centre: np.ndarray | None = None  # tracked person centre, world frame
        # the depth of regions ``refuse`` was told are not a person (NaN elsewhere)
        self._refused = np.full((intrinsics.height, intrinsics.width), np.nan, np.float32)
        self.transform = world_from_camera(None)

    def _find_floor(self, points: np.ndarray) -> None:
        self._floor_attempts -= 1
        if len(points) < 500:
            return
        # the floor is below the camera: try the lower half of the points (camera y down)
        lower = points[points[:, 1] > np.median(points[:, 1])]
        up = np.array([0.0, -1.0, 0.0])
        for _ in range(4):  # walls may hold more points than the floor: peel them off
            if len(lower) < 200:
                return
            plane = self.floor_finder(lower)
            if plane is None:
                return
            normal = plane.normal if plane.offset > 0 else -plane.normal
            offset = abs(plane.offset)
            if normal @ up >= np.cos(np.radians(35.0)) and offset > 0.2 and self._floor_like(plane, lower):
                break
            lower = lower[np.abs(plane.distance(lower)) > 0.05]
        else:
            return
        self.floor = Plane(normal / np.linalg.norm(normal), float(offset))
        self.transform = world_from_camera(self.floor)

    def _floor_like(self, plane: Plane, points: np.ndarray) -> bool:
        """Is ``plane`` a floor rather than the soles and shins of a person standing alone in
        the view (a sensor whose background was cut away)? Its inliers among ``points`` must
        spread ``min_floor_extent`` metres one way (across or along the view) and half that the
        other (5-95 % of them; a person's feet cover about 0.6 x 0.5 m)."""
        inliers = points[np.abs(plane.distance(points)) < 0.03]
        if len(inliers) < 50:
            return False
        low, high = np.percentile(inliers, [5, 95], axis=0)
        # across: camera x; along: the depth (both nearly in the plane of a floor)
        spread = sorted((high[0] - low[0], high[2] - low[2]))
        return bool(spread[1] >= self.min_floor_extent and spread[0] >= 0.5 * self.min_floor_extent)

    def segment(self, depth: np.ndarray) -> Segmentation:
        """The person in ``depth (H, W)`` float32 metres (NaN = none); updates the tracker."""
        depth = np.asarray(depth, dtype=np.float32)
        if self.step > 1:
            depth = np.ascontiguousarray(depth[:: self.step, :: self.step])
        valid = np.isfinite(depth)
        if self.floor is None and self._floor_attempts > 0:
            step = max(1, int(np.sqrt(valid.sum() / 20000.0)))
            sub = np.zeros_like(valid)
            sub[::step, ::step] = valid[::step, ::step]
            self._find_floor(backproject(depth, self.intrinsics, sub)[0])
        candidate = valid.copy()
        fx, fy = pixel_rays(self.intrinsics)
        if self.floor is not None:
            n, d = self.floor.normal, self.floor.offset
            # distance of each pixel's point to the plane, without building the point cloud
            height = depth * (n[0] * fx[None, :] + n[1] * fy[:, None] + n[2]) + d
            with np.errstate(invalid="ignore"):
                candidate &= height > self.floor_tolerance
        if self.background is not None:
            candidate &= ~self.background.is_background(depth)
        edges = depth_edges(depth)
        candidate &= ~edges
        count, labels = cv2.connectedComponents(candidate.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        count -= 1  # the background label 0
        mask = np.zeros_like(valid)
        found = False
        if count:
            mask, found = self._choose(depth, labels, count, fx, fy)
        if found:
            # the rims cut away as depth edges belong to the person when they are near it
            known = self._floor_or_background(depth)
            grown = dilate(mask, 1) & valid & ~mask
            if grown.any():
                with np.errstate(invalid="ignore"):
                    near = np.abs(depth - cv2.dilate(np.where(mask, depth, np.float32(0.0)), _SQUARE)) < 0.1
                mask |= grown & near & (candidate | ~known)
            if self.attach_reach:
                mask = self._attach(depth, mask, valid & ~edges & ~known)
        points, pixels = backproject(depth, self.intrinsics, mask)
        if found:
            world = points @ self.transform[:, :3].T + self.transform[:, 3]
            self.centre = np.median(world, axis=0)
        if found and self.background is not None and self.background.walls is None and self.floor_finder is not None:
            self.background.set_walls(self._wall_depth(depth, mask))
        if self.background is not None:
            # never learn the space around the person: a person standing still stays foreground
            protect = np.ones_like(mask)
            if found:
                R, t = self.transform[:, :3], self.transform[:, 3]
                wx = depth * (R[0, 0] * fx[None, :] + R[0, 1] * fy[:, None] + R[0, 2]) + t[0] - self.centre[0]
                wz = depth * (R[2, 0] * fx[None, :] + R[2, 1] * fy[:, None] + R[2, 2]) + t[2] - self.centre[2]
                person_depth = float(np.median(points[:, 2]))
                with np.errstate(invalid="ignore"):
                    protect = (np.hypot(wx, wz) < self.radius + 0.2) & (np.abs(depth - person_depth) < 0.4)
                protect |= dilate(mask, 4)
            # near the floor, depth (at the feet: the person's own) must not fill never-seen pixels
            self.background.update(depth, protect, low=self._near_floor(depth, 0.3))
        return Segmentation(
            mask, points, pixels, self.floor, self.transform.copy(), found, depth, self.intrinsics, self.step
        )

    def _wall_depth(self, depth: np.ndarray, person: np.ndarray, walls: int = 3) -> np.ndarray:
        """``(H, W)`` the depth of the room's walls, NaN elsewhere: up to ``walls`` vertical planes
        (normal within 20 degrees of horizontal) found by ``floor_finder`` among the frame's
        points off the person and the floor, each holding at least 15 % of them; each wall's
        depth is given inside the convex hull of its inlier pixels only (a plane extended past
        what was seen, e.g. a side wall's across the room, says nothing)."""
        out = np.full(depth.shape, np.nan, np.float32)
        off = np.isfinite(depth) & ~dilate(person, 3) & ~self._near_floor(depth, self.floor_tolerance)
        step = max(1, int(np.sqrt(off.sum() / 8000.0)))
        sub = np.zeros_like(off)
        sub[::step, ::step] = off[::step, ::step]
        points, pixels = backproject(depth, self.intrinsics, sub)
        total = len(points)
        up = self.transform[1, :3]  # the world's up in the camera frame
        fx, fy = pixel_rays(self.intrinsics)
        for _ in range(walls):
            if len(points) < max(200, 0.15 * total):
                break
            plane = self.floor_finder(points)
            if plane is None:
                break
            inlier = np.abs(plane.distance(points)) < 0.03
            if inlier.sum() < 0.15 * total:
                break
            if abs(plane.normal @ up) < np.sin(np.radians(20.0)):
                hull = cv2.convexHull(pixels[inlier].astype(np.int32))
                region = np.zeros(depth.shape, np.uint8)
                cv2.fillConvexPoly(region, hull, 1)
                n, d = plane.normal, plane.offset
                with np.errstate(divide="ignore", invalid="ignore"):
                    z = -d / (n[0] * fx[None, :] + n[1] * fy[:, None] + n[2])
                use = region.astype(bool) & np.isnan(out) & (z > 0)
                out[use] = z[use]
            points, pixels = points[~inlier], pixels[~inlier]
        return out

    def refuse(self, seg: Segmentation) -> None:
        """``seg`` (the last ``segment``'s answer) is not a person (a person detector said so: a
        box, a chair): search again next frame, and never start on a region still at the depth
        it had here (a thing that stays put; a person who moves off it is found as usual)."""
        self._refused[seg.mask] = seg.depth[seg.mask]
        self.centre = None

    def _attach(self, depth: np.ndarray, mask: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """``mask`` with the bits of a thin limb (a forearm seen edge-on, a hand) that missing
        readings and 4-connectivity cut off the body, each too small to be a component of its
        own: the pieces of ``allowed`` (8-connected, ``attach_min`` pixels to ``attach_piece``
        of the mask's) within ``attach_reach`` pixels of the mask whose depth is within
        ``attach_tolerance`` metres of their nearest mask pixel's, repeated from what was added
        (``attach_passes`` times at most). A large region (a wall or the floor not yet known as
        background) and lone speckles are never taken; ``allowed`` and the far side of any
        8-neighbour depth jump are left out, so a hand in front of a wall is a piece of its own."""
        reach = self.attach_reach
        rows, cols = np.nonzero(mask)
        span = reach * self.attach_passes
        r0, r1 = max(rows.min() - span, 0), rows.max() + span + 1
        c0, c1 = max(cols.min() - span, 0), cols.max() + span + 1
        window = depth[r0:r1, c0:c1]
        inside = mask[r0:r1, c0:c1].copy()
        # not the far side of a jump to any of the 8 neighbours: what lies behind a limb's rim
        free = allowed[r0:r1, c0:c1] & ~inside & ~depth_edges(window, neighbours=8)
        _, labels, stats, _ = cv2.connectedComponentsWithStats(free.view(np.uint8), connectivity=8)
        area = stats[:, cv2.CC_STAT_AREA]
        small = (area <= max(20, self.attach_piece * len(rows))) & (area >= self.attach_min)
        small[0] = False
        free &= small[labels]
        grown = inside
        for _ in range(self.attach_passes):
            zone = cv2.dilate(grown.view(np.uint8), _SQUARE, iterations=reach).view(bool) & free & ~inside
            if not zone.any():
                break
            near_rows, near_cols = nearest_set_pixel(inside)
            with np.errstate(invalid="ignore"):
                step = window - window[near_rows, near_cols]
                grown = zone & (np.abs(step) < self.attach_tolerance)
            if not grown.any():
                break
            inside = inside | grown
        out = mask.copy()
        out[r0:r1, c0:c1] = inside
        return out

    def _near_floor(self, depth: np.ndarray, height_m: float) -> np.ndarray:
        if self.floor is None:
            return np.zeros(depth.shape, dtype=bool)
        fx, fy = pixel_rays(self.intrinsics)
        n, d = self.floor.normal, self.floor.offset
        height = depth * (n[0] * fx[None, :] + n[1] * fy[:, None] + n[2]) + d
        with np.errstate(invalid="ignore"):
            return height <= height_m

    def _floor_or_background(self, depth: np.ndarray) -> np.ndarray:
        out = np.zeros(depth.shape, dtype=bool)
        if self.background is not None:
            out |= self.background.is_background(depth)
        if self.floor is not None:
            fx, fy = pixel_rays(self.intrinsics)
            n, d = self.floor.normal, self.floor.offset
            height = depth * (n[0] * fx[None, :] + n[1] * fy[:, None] + n[2]) + d
            with np.errstate(invalid="ignore"):
                out |= height <= self.floor_tolerance
        return out

    def _choose(
        self, depth: np.ndarray, labels: np.ndarray, count: int, fx: np.ndarray, fy: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        rows, cols = np.nonzero(labels)
        lab = labels[rows, cols]
        keep = sizes[lab] >= 20
        rows, cols, lab = rows[keep], cols[keep], lab[keep]
        z = depth[rows, cols].astype(np.float64)
        points = np.stack([fx[cols] * z, fy[rows] * z, z], axis=1)
        world = points @ self.transform[:, :3].T + self.transform[:, 3]
        if self.centre is None:
            best, best_score = 0, -np.inf
            with np.errstate(invalid="ignore"):
                refused = np.abs(z - self._refused[rows, cols]) < 0.05 + 0.01 * z  # NaN: never refused
            for k in np.unique(lab):
                members = lab == k
                if members.sum() < self.min_points or refused[members].mean() > 0.7:
                    continue
                w = world[members]
                low, high = np.percentile(w, [2, 98], axis=0)
                extent = high - low
                horizontal = max(extent[0], extent[2])
                if not (0.5 < extent[1] < 2.4 and horizontal < 1.6):
                    continue
                u = cols[members].mean() / self.intrinsics.width - 0.5
                v = rows[members].mean() / self.intrinsics.height - 0.5
                # walls and furniture run off the image's sides and top; a person rarely does
                c, r = cols[members], rows[members]
                border = ((c <= 1) | (c >= self.intrinsics.width - 2) | (r <= 1)).sum()
                score = np.log(members.sum()) - 3.0 * np.hypot(u, v) - 3.0 * (border > 5)
                if score > best_score:
                    best, best_score = k, score
            if best == 0:
                return np.zeros(depth.shape, dtype=bool), False
            centre = np.median(world[lab == best], axis=0)
        else:
            centre = self.centre
        offset = world - centre
        inside = np.hypot(offset[:, 0], offset[:, 2]) < self.radius
        if self.floor is None:
            inside &= np.abs(offset[:, 1]) < 1.3
        per_label = np.bincount(lab, weights=inside, minlength=count + 1)
        totals = np.bincount(lab, minlength=count + 1)
        chosen = (per_label >= 0.6 * np.maximum(totals, 1)) & (totals > 0)
        selected = chosen[lab] & inside
        if selected.sum() < self.min_points:
            if self.centre is not None:
                self.centre = None  # lost: search again next frame
            return np.zeros(depth.shape, dtype=bool), False
        mask = np.zeros(depth.shape, dtype=bool)
        mask[rows[selected], cols[selected]] = True
        return mask, True
