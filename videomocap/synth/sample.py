"""One synthetic sample: a posed body seen by a camera, rendered, degraded and annotated.

``truth(body, dofs, camera)`` gives the ground truth of one frame (24 keypoints and the ASF
bone ends, world and camera frame, pixels); ``visibility`` marks keypoints visible (2),
occluded (1, by the body itself or an occluder) or truncated (0, outside the image or behind
the camera), COCO's convention; ``render_colour`` / ``render_depth`` make the images;
``coco_annotation`` writes the annotation record (COCO keypoints + 3D, camera and frame fields).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from videomocap.body import KEYPOINT_DEPTH_TOLERANCE, KEYPOINT_NAMES, Body
from videomocap.skeleton import forward_kinematics
from videomocap.synth import appearance as looks
from videomocap.synth.cameras import Camera
from videomocap.synth.render import Appearance, Renderer
from videomocap.synth.sensor import degrade_colour, kinect_depth

# COCO-style limb list over KEYPOINT_NAMES (1-based, as COCO's categories.skeleton)
_LIMBS = [("left_ankle", "left_knee"), ("left_knee", "left_hip"), ("right_ankle", "right_knee"),
          ("right_knee", "right_hip"), ("left_hip", "right_hip"), ("left_shoulder", "left_hip"),
          ("right_shoulder", "right_hip"), ("left_shoulder", "right_shoulder"), ("left_shoulder", "left_elbow"),
          ("right_shoulder", "right_elbow"), ("left_elbow", "left_wrist"), ("right_elbow", "right_wrist"),
          ("left_eye", "right_eye"), ("nose", "left_eye"), ("nose", "right_eye"), ("left_eye", "left_ear"),
          ("right_eye", "right_ear"), ("neck", "head_top"), ("left_ankle", "left_heel"),
          ("right_ankle", "right_heel"), ("left_ankle", "left_big_toe"), ("right_ankle", "right_big_toe")]
COCO_SKELETON = [[KEYPOINT_NAMES.index(a) + 1, KEYPOINT_NAMES.index(b) + 1] for a, b in _LIMBS]
COCO_CATEGORY = {"id": 1, "name": "person", "supercategory": "person",
                 "keypoints": list(KEYPOINT_NAMES), "skeleton": COCO_SKELETON}
_TOLERANCE = np.array([KEYPOINT_DEPTH_TOLERANCE[name] for name in KEYPOINT_NAMES])


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one frame: ``keypoints_world``/``keypoints_camera (24, 3)`` metres,
    ``pixels (24, 2)``; ``joints_world``/``joints_camera (J, 3)`` the ASF bone ends (skeleton
    order; ``root`` its position)."""

    keypoints_world: np.ndarray
    keypoints_camera: np.ndarray
    pixels: np.ndarray
    joints_world: np.ndarray
    joints_camera: np.ndarray


def truth(body: Body, dofs: np.ndarray, camera: Camera) -> FrameTruth:
    """Ground truth for dofs ``(D,)`` seen by ``camera``."""
    keypoints = body.landmarks(dofs)
    joints = forward_kinematics(body.skeleton, dofs)
    kc = camera.to_camera(keypoints)
    return FrameTruth(keypoints, kc, camera.project(kc), joints, camera.to_camera(joints))


def visibility(frame: FrameTruth, camera: Camera, depth: np.ndarray, occluder: np.ndarray | None = None) -> np.ndarray:
    """COCO visibility ``(24,) int``: 0 truncated (outside the image or behind the camera),
    1 occluded (the rendered surface at the keypoint's pixel is nearer than the keypoint by
    more than its ``KEYPOINT_DEPTH_TOLERANCE``, or an occluder covers it), 2 visible.
    ``depth (H, W)`` is the clean body(+scene) render, NaN where empty."""
    u, v = frame.pixels[:, 0], frame.pixels[:, 1]
    z = frame.keypoints_camera[:, 2]
    inside = (z > 0.05) & (u > -0.5) & (u < camera.width - 0.5) & (v > -0.5) & (v < camera.height - 0.5)
    out = np.zeros(len(u), dtype=np.int64)
    ui = np.clip(np.round(u), 0, camera.width - 1).astype(int)
    vi = np.clip(np.round(v), 0, camera.height - 1).astype(int)
    surface = depth[vi, ui]
    hidden = np.isfinite(surface) & (surface < z - _TOLERANCE)
    if occluder is not None:
        hidden |= occluder[vi, ui]
    out[inside] = np.where(hidden[inside], 1, 2)
    return out


def person_box(pixels: np.ndarray, depth: np.ndarray | None = None) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` pixel box of the person: the rendered body if given, else keypoints."""
    if depth is not None and np.isfinite(depth).any():
        rows, cols = np.nonzero(np.isfinite(depth))
        return float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1)
    return float(pixels[:, 0].min()), float(pixels[:, 1].min()), float(pixels[:, 0].max()), float(pixels[:, 1].max())


def crop_around(camera: Camera, pixels: np.ndarray, rng: np.random.Generator, width: int, height: int,
                scale: tuple[float, float] = (1.1, 1.5), shift: float = 0.1) -> Camera:
    """A crop camera around the keypoints' box (as a person detector would cut, aspect kept
    to ``width/height``), its size ``scale`` x the box and its centre jittered by ``shift``."""
    x0, y0, x1, y1 = person_box(pixels)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    bw, bh = max(x1 - x0, 8.0), max(y1 - y0, 8.0)
    aspect = width / height
    bw, bh = max(bw, bh * aspect), max(bh, bw / aspect)
    s = rng.uniform(*scale)
    bw, bh = bw * s, bh * s
    cx += rng.normal(0.0, shift) * bw
    cy += rng.normal(0.0, shift) * bh
    return camera.cropped(cx - bw / 2, cy - bh / 2, bw, bh, width, height)


def _quad_triangles(quads: list[np.ndarray]) -> np.ndarray:
    """``(2 N, 3, 3)``: each quad ``(4, 3)`` (corners in order) as two triangles."""
    return np.asarray([q[list(t)] for q in quads for t in ((0, 1, 2), (0, 2, 3))])


def scene_triangles(rng: np.random.Generator, camera: Camera, person: np.ndarray) -> np.ndarray:
    """A room for depth renders ``(N, 3, 3)`` metres: the floor (y = 0) and a wall 0.5-3 m behind
    the person across the view (sometimes a second, side wall)."""
    size = 30.0
    floor = np.array([[-size, 0, -size], [size, 0, -size], [size, 0, size], [-size, 0, size]], float)
    quads = [floor + [person[0], 0, person[2]]]
    eye = camera.position
    back = np.array([person[0] - eye[0], 0.0, person[2] - eye[2]])
    back /= max(np.linalg.norm(back), 1e-6)
    up = np.array([0.0, 3.0, 0.0])
    if rng.uniform() < 0.85:
        centre = (person + back * rng.uniform(0.5, 3.0)) * [1, 0, 1]
        angle = rng.normal(0.0, 0.3)
        side = np.cross(back, [0.0, 1.0, 0.0])
        side = side * math.cos(angle) + back * math.sin(angle)
        a, b = centre - side * size, centre + side * size
        quads.append(np.array([a, b, b + up, a + up]))
        if rng.uniform() < 0.4:  # a side wall, meeting the back wall
            corner = centre + side * rng.uniform(1.0, 3.0) * rng.choice([-1, 1])
            far = corner - back * size
            quads.append(np.array([corner, far, far + up, corner + up]))
    return _quad_triangles(quads)


def occluder_triangles(rng: np.random.Generator, camera: Camera, person: np.ndarray) -> np.ndarray:
    """Something between the camera and the person ``(N, 3, 3)`` metres, for depth renders:
    a low box 0.6-1 m in front of them (a table, a crate: 0.6-1 m high, hiding the legs) or a
    tall narrow panel 35-60 % of the way from the camera (a pillar, a door frame's edge: 2.5 m
    high, 0.3-0.5 m wide, beside the line of sight so that the person passes behind it).
    ``person (3,)``: where they are on average (its height is ignored; the floor is y = 0)."""
    eye = camera.position
    ahead = np.array([person[0] - eye[0], 0.0, person[2] - eye[2]])
    distance = max(float(np.linalg.norm(ahead)), 1e-6)
    ahead /= distance
    side = np.cross(ahead, [0.0, 1.0, 0.0])
    foot = np.array([person[0], 0.0, person[2]])
    if rng.uniform() < 0.5:
        width, height, depth = rng.uniform(0.6, 1.2), rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.6)
        centre = foot - ahead * min(rng.uniform(0.6, 1.0), 0.5 * distance) + side * rng.normal(0.0, 0.15)
    else:
        width, height, depth = rng.uniform(0.3, 0.5), 2.5, rng.uniform(0.2, 0.4)
        centre = foot - ahead * distance * rng.uniform(0.4, 0.65)
        centre = centre + side * rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.35) * distance / 3.0
    a, b, up = side * width / 2, ahead * depth / 2, np.array([0.0, height, 0.0])
    corners = [centre - a - b, centre + a - b, centre + a + b, centre - a + b]  # on the floor
    quads = [np.array([corners[k], corners[(k + 1) % 4], corners[(k + 1) % 4] + up, corners[k] + up]) for k in range(4)]
    quads.append(np.array([c + up for c in corners]))  # the top
    return _quad_triangles(quads)


def render_colour(renderer: Renderer, body: Body, dofs: np.ndarray, camera: Camera, rng: np.random.Generator,
                  appearance: Appearance | None = None, *, occluders: bool = True, degrade: bool = True,
                  jpeg: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Colour sample: ``(image (H, W, 3) uint8, parts (H, W) uint8, clean depth (H, W), occluder
    mask (H, W) bool)``: the lit body over a background photo, maybe an occluder, camera
    artefacts (``jpeg=False`` leaves compression to the caller that writes a JPEG anyway)."""
    appearance = appearance or looks.random_appearance(rng)
    renderer.set_body(body)
    out = renderer.render(camera, body.bone_transforms(dofs), appearance, colour=True, parts=True)
    alpha = np.isfinite(out.depth)
    background = looks.random_background(rng, camera.width, camera.height)
    image = np.where(alpha[..., None], out.colour, background)
    # soften the silhouette a little: renders are aliased, photographs are not
    import cv2

    soft = cv2.GaussianBlur(alpha.astype(np.float32), (3, 3), 0.6)[..., None]
    image = (soft * np.where(alpha[..., None], out.colour, image) + (1 - soft) * background).astype(np.uint8)
    mask = np.zeros(alpha.shape, bool)
    if occluders and rng.uniform() < 0.3 and alpha.any():
        mask, texture = looks.random_occluder(rng, camera.width, camera.height, person_box(np.zeros((1, 2)), out.depth))
        image = np.where(mask[..., None], texture, image)
    if degrade:
        image = degrade_colour(image, rng, jpeg=jpeg)
    parts = np.where(mask, 255, out.parts).astype(np.uint8)
    return image, parts, out.depth, mask


def render_depth(renderer: Renderer, body: Body, dofs: np.ndarray, camera: Camera, rng: np.random.Generator,
                 *, room: bool = True, sensor: bool = True, appearance: Appearance | None = None,
                 occluder: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth sample: ``(sensor depth (H, W) float32 metres NaN = none, clean body(+room) depth,
    parts (H, W) uint8)`` with floor and walls (``room``), a box or a pillar in front of the
    person (``occluder``, ``occluder_triangles``; drawn after the room) and the Kinect model
    (``sensor``; hair loses readings)."""
    renderer.set_body(body)
    transforms = body.bone_transforms(dofs)
    person = transforms[0, :, 3] * [1, 0, 1]
    scene = scene_triangles(rng, camera, person) if room else None
    if occluder:
        extra = occluder_triangles(rng, camera, person)
        scene = extra if scene is None else np.concatenate([scene, extra])
    appearance = appearance or looks.random_appearance(rng)
    out = renderer.render(camera, transforms, appearance, scene, colour=False, parts=True, dark=sensor)
    depth = kinect_depth(out.depth, camera.fx, rng, dark=out.dark) if sensor else out.depth
    return depth, out.depth, out.parts


def coco_annotation(annotation_id: int, image_id: int, frame: FrameTruth, vis: np.ndarray, body: Body,
                    depth: np.ndarray | None = None) -> dict:
    """A COCO keypoint annotation with the 3D fields: ``keypoints_3d_camera``/``_world`` (by
    keypoint name) and ``joints_3d_camera``/``_world`` (by ASF bone name), metres."""
    keypoints = np.concatenate([frame.pixels, vis[:, None]], axis=1)
    keypoints[vis == 0, :2] = 0.0  # COCO: unlabelled points are (0, 0, 0)
    x0, y0, x1, y1 = person_box(frame.pixels[vis > 0] if (vis > 0).any() else frame.pixels, depth)
    names = body.skeleton.names
    return {
        "id": annotation_id, "image_id": image_id, "category_id": 1, "iscrowd": 0,
        "keypoints": [round(float(x), 3) for x in keypoints.ravel()],
        "num_keypoints": int((vis > 0).sum()),
        "bbox": [x0, y0, x1 - x0, y1 - y0], "area": float((x1 - x0) * (y1 - y0)),
        "keypoints_2d_all": [[round(float(a), 3), round(float(b), 3)] for a, b in frame.pixels],
        "visibility": vis.tolist(),
        "keypoints_3d_camera": _named(KEYPOINT_NAMES, frame.keypoints_camera),
        "keypoints_3d_world": _named(KEYPOINT_NAMES, frame.keypoints_world),
        "joints_3d_camera": _named(names, frame.joints_camera),
        "joints_3d_world": _named(names, frame.joints_world),
    }


def _named(names, points: np.ndarray) -> dict[str, list[float]]:
    return {n: [round(float(c), 5) for c in p] for n, p in zip(names, points, strict=True)}
