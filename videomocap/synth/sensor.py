"""Sensor models: a Kinect-like structured-light depth camera and colour camera artefacts.

``kinect_depth`` turns a clean depth render into what a Kinect v1 / Xtion delivers (Khoshelham
and Elberink 2012; Nguyen et al. 2012): the projector 7.5 cm beside the camera leaves shadows
beside near objects; depth comes from disparity quantised to 1/8 pixel at the native 640 x 480
(so the step grows with z squared) with sub-pixel noise, plus a smooth low-frequency error;
readings vanish outside 0.5-4.5 m, at depth edges and on grazing surfaces.
``degrade_colour`` adds blur (motion or defocus), sensor noise, colour gain and JPEG.
"""

from __future__ import annotations

import cv2
import numpy as np

KINECT_BASELINE_M = 0.075
KINECT_NATIVE_FX = 580.0  # pixels at 640 x 480: disparity is measured at this resolution
KINECT_RANGE_M = (0.5, 4.5)


def projector_shadow(depth: np.ndarray, fx: float, baseline: float = KINECT_BASELINE_M) -> np.ndarray:
    """Pixels ``(H, W) bool`` the projector (``baseline`` metres to the camera's +x) cannot see.

    A pixel at column ``u`` and depth ``z`` is lit from projector column ``u - fx b / z``; it is in
    shadow when a pixel to its right (nearer, larger disparity) is lit from a column at or left
    of it (running minimum from the right), i.e. the shadow falls to the left of near objects.
    """
    z = np.where(np.isfinite(depth), depth, np.inf)
    u = np.arange(depth.shape[1], dtype=np.float64)
    q = u[None, :] - fx * baseline / z
    q = np.where(np.isfinite(z), q, np.inf)
    running = np.minimum.accumulate(q[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([running[:, 1:], np.full((depth.shape[0], 1), np.inf)], axis=1)
    return np.isfinite(z) & (right_min < q - 0.5)


def kinect_depth(depth: np.ndarray, fx: float, rng: np.random.Generator, *, noise_px: float = 0.07,
                 edge_holes: float = 0.5, grazing_cos: float = 0.15, dark: np.ndarray | None = None,
                 dark_loss: float = 0.6) -> np.ndarray:
    """A Kinect-like reading ``(H, W) float32`` metres (NaN = no reading) of a clean ``depth``
    render ``(H, W)`` (NaN = nothing) taken with focal length ``fx`` pixels. ``dark (H, W)``
    marks IR-dark surfaces (hair), lost in blobs with probability ``dark_loss``."""
    h, w = depth.shape
    fb = KINECT_NATIVE_FX * KINECT_BASELINE_M  # disparity in native pixels: d = f_native b / z
    valid = np.isfinite(depth)
    out = np.where(valid, depth, np.nan).astype(np.float64)
    shadow = projector_shadow(depth, fx)
    # smooth low-frequency error (calibration residue, ~0.1 % of depth) + per-pixel disparity noise
    low = cv2.resize(rng.normal(0.0, 1.0, (max(2, h // 40), max(2, w // 40))), (w, h), interpolation=cv2.INTER_CUBIC)
    disparity = fb / np.where(valid, out, 1.0)
    disparity += rng.normal(0.0, noise_px, (h, w)) + 0.04 * low
    disparity = np.round(disparity * 8.0) / 8.0  # 1/8-pixel sub-pixel disparity steps
    out = np.where(valid, fb / np.maximum(disparity, 1e-3), np.nan)
    # holes: out of range, projector shadow, depth edges (randomly 0-2 px wide), grazing angles
    holes = ~valid | shadow | (out < KINECT_RANGE_M[0]) | (out > KINECT_RANGE_M[1])
    filled = np.where(valid, depth, 20.0).astype(np.float32)
    gy, gx = np.gradient(filled)
    edge = np.hypot(gx, gy) > 0.04 * filled + 0.02
    if edge_holes > 0:
        grow = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        holes |= edge | (grow & (rng.uniform(size=(h, w)) < edge_holes))
    if grazing_cos > 0:
        cos = _view_cosine(filled, fx, gx, gy)
        holes |= valid & (cos < grazing_cos * rng.uniform(0.5, 1.5, size=(h, w)))
    if dark is not None and dark.any():
        blobs = cv2.resize(rng.uniform(size=(max(2, h // 8), max(2, w // 8))), (w, h), interpolation=cv2.INTER_LINEAR)
        holes |= dark & (blobs < dark_loss)
    speckle = rng.uniform(size=(h, w)) < 0.002
    holes |= cv2.dilate(speckle.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
    return np.where(holes, np.nan, out).astype(np.float32)


def _view_cosine(depth: np.ndarray, fx: float, gx: np.ndarray | None = None, gy: np.ndarray | None = None
                 ) -> np.ndarray:
    """|cos| of the angle between the surface normal and the viewing ray per pixel ``(H, W)``,
    from depth gradients (``gx``, ``gy`` per pixel, computed if not given); principal point
    at the image centre."""
    h, w = depth.shape
    if gx is None or gy is None:
        gy, gx = np.gradient(depth)
    # normal of z(u, v): (-dz/dx, -dz/dy, 1) with dx = z / fx per pixel; ray (x/z, y/z, 1)
    k = fx / np.maximum(depth, 1e-6)
    nx, ny = -gx * k, -gy * k
    rx = ((np.arange(w, dtype=np.float32) - (w - 1) / 2.0) / fx)[None, :]
    ry = ((np.arange(h, dtype=np.float32) - (h - 1) / 2.0) / fx)[:, None]
    dot = nx * rx + ny * ry + 1.0
    return np.abs(dot) / np.sqrt((nx * nx + ny * ny + 1.0) * (rx * rx + ry * ry + 1.0))


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """Metres ``(H, W)`` float (NaN = none) -> millimetres ``(H, W) uint16`` (0 = none)."""
    mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def degrade_colour(image: np.ndarray, rng: np.random.Generator, *, jpeg: bool = True) -> np.ndarray:
    """Camera artefacts on ``(H, W, 3) uint8`` RGB: motion or defocus blur (sometimes),
    gain/gamma, Gaussian and shot noise, and (returned decoded) JPEG compression."""
    out = image.astype(np.float32)
    r = rng.uniform()
    if r < 0.25:  # motion blur along a random direction
        length = int(rng.integers(3, 9))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2, :] = 1.0 / length
        rot = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), float(rng.uniform(0, 180)), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (length, length))
        out = cv2.filter2D(out, -1, kernel / max(kernel.sum(), 1e-6))
    elif r < 0.45:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.4, 1.3)))
    gamma = rng.uniform(0.8, 1.25)
    out = 255.0 * (np.clip(out, 0, 255) / 255.0) ** gamma * rng.uniform(0.85, 1.15)
    sigma = rng.uniform(0.0, 6.0)
    noise = rng.standard_normal(out.shape, dtype=np.float32)
    out += noise * np.float32(sigma) * (1.0 + 0.02 * np.sqrt(np.maximum(out, 0)))
    out = np.clip(out, 0, 255).astype(np.uint8)
    if jpeg:
        ok, data = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(35, 95))])
        out = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)
