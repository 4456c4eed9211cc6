"""Training data of the keypoint network: the real annotated photographs of
``real_train`` mapped by name onto ``KEYPOINT_NAMES`` (DESIGN.md "Keypoints"), the pre-rendered
synthetic shards (``scripts/render_keypoint_shard.py``), and the augmentation that turns a
labelled person into one training crop.

A sample is ``(image (H, W, 3) uint8 RGB, keypoints (24, 3) float32)``: x, y in pixels of the
image and COCO visibility (0 unlabelled: no loss; 1 labelled, occluded; 2 visible), plus a
``symmetric`` flag for sets whose left/right are image-side (Buffy): their loss takes the better
of the two left/right assignments.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from videomocap.body import KEYPOINT_NAMES, MIRROR_INDEX
from videomocap.detection import roi_affine, roi_from_box

K = len(KEYPOINT_NAMES)
LIMBS12 = [
    KEYPOINT_NAMES.index(n)
    for n in (
        "left_shoulder",
        "right_shoulder",
        "left_elbow",
        "right_elbow",
        "left_wrist",
        "right_wrist",
        "left_hip",
        "right_hip",
        "left_knee",
        "right_knee",
        "left_ankle",
        "right_ankle",
    )
]
# index of each keypoint's mirror image (left <-> right), for flips and the symmetric loss
FLIP = MIRROR_INDEX

_COCO = {n: n for n in KEYPOINT_NAMES[:17]}
_LIMB_NAMES = {n: n for n in KEYPOINT_NAMES[5:17]}
# dataset joint name -> our name; names not listed are not used (never guessed)
NAME_MAPS: dict[str, dict[str, str]] = {
    "lsp": {**_LIMB_NAMES, "neck": "neck", "head_top": "head_top"},
    "lspet": {**_LIMB_NAMES, "neck": "neck", "head_top": "head_top"},
    # image-side labels: stored under the left_/right_ names of the image side, loss symmetric;
    # head_top is the head stick's end away from the torso, as LSP's (head_bottom: not our neck)
    "buffy": {
        "head_top": "head_top",
        "image_left_shoulder": "left_shoulder",
        "image_left_elbow": "left_elbow",
        "image_left_wrist": "left_wrist",
        "image_right_shoulder": "right_shoulder",
        "image_right_elbow": "right_elbow",
        "image_right_wrist": "right_wrist",
    },
    "coco": _COCO,
    "ochuman": _COCO,
    "mpii": {**_LIMB_NAMES, "pelvis": "pelvis", "upper_neck": "neck", "head_top": "head_top"},
    "mhp": {**_LIMB_NAMES, "pelvis": "pelvis", "upper_neck": "neck", "head_top": "head_top"},
    # AI Challenger's and CrowdPose's "neck" is the neck base (between the shoulders): not ours
    "aic": {**_LIMB_NAMES, "head_top": "head_top"},
    "crowdpose": {**_LIMB_NAMES, "head": "head_top"},
    # PoseTrack's head_bottom is MPII's upper_neck (DESIGN.md table)
    "posetrack18": {**_LIMB_NAMES, "nose": "nose", "head_bottom": "neck", "head_top": "head_top"},
}
SYMMETRIC_SETS = {"buffy"}


@dataclass
class Person:
    """One labelled person: ``image`` RGB uint8 (or a path, read lazily), ``keypoints (24, 3)``,
    ``box (x0, y0, x1, y1)`` pixels, ``source`` name, ``symmetric`` left/right."""

    image: np.ndarray | str
    keypoints: np.ndarray
    box: tuple[float, float, float, float]
    source: str
    symmetric: bool = False

    def rgb(self) -> np.ndarray:
        if isinstance(self.image, np.ndarray):
            return self.image
        return read_rgb(self.image)


def read_rgb(path: str | Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def map_keypoints(values: list[float], names: list[str], mapping: dict[str, str]) -> np.ndarray:
    """COCO ``[x, y, v] * J`` in the dataset's ``names`` -> ``(24, 3)`` by ``mapping``."""
    src = np.asarray(values, np.float32).reshape(-1, 3)
    out = np.zeros((K, 3), np.float32)
    for j, name in enumerate(names):
        if name in mapping and src[j, 2] > 0:
            out[KEYPOINT_NAMES.index(mapping[name])] = src[j]
    return out


def load_coco_people(
    annotations: str | Path,
    mapping: dict[str, str],
    split: str | None,
    source: str,
    symmetric: bool = False,
    in_memory: bool = True,
) -> list[Person]:
    """The persons of a COCO-keypoint file (``real_train`` / ``real`` layout) of ``split``
    (``None``: all), keypoints mapped by ``mapping``; persons left with no labelled point are
    dropped."""
    path = Path(annotations)
    doc = json.loads(path.read_text())
    images = {im["id"]: im for im in doc["images"]}
    names = doc["keypoint_names"]
    cache: dict[int, np.ndarray] = {}
    people = []
    for ann in doc["annotations"]:
        im = images[ann["image_id"]]
        if split is not None and im.get("split") != split:
            continue
        kp = map_keypoints(ann["keypoints"], names, mapping)
        if (kp[:, 2] > 0).sum() < 2:
            continue
        file = str(path.parent / im["file_name"])
        if in_memory:
            if im["id"] not in cache:
                cache[im["id"]] = read_rgb(file)
            image: np.ndarray | str = cache[im["id"]]
        else:
            image = file
        x, y, w, h = ann["bbox"]
        people.append(Person(image, kp, (x, y, x + w, y + h), source, symmetric))
    return people


def load_real_train(root: str | Path, split: str) -> list[Person]:
    """All of ``real_train`` (lsp, lspet, buffy, mmpose_tests/*) of ``split``."""
    root = Path(root)
    people: list[Person] = []
    for name in ("lsp", "lspet", "buffy"):
        people += load_coco_people(
            root / name / "annotations.json", NAME_MAPS[name], split, name, name in SYMMETRIC_SETS
        )
    for folder in sorted((root / "mmpose_tests").glob("*/annotations.json")):
        name = folder.parent.name
        people += load_coco_people(folder, NAME_MAPS[name], split, name)
    return people


def keypoint_box(keypoints: np.ndarray, margin: float = 0.1) -> tuple[float, float, float, float]:
    """The labelled keypoints' extent plus ``margin`` of the larger side (real_train's bbox rule)."""
    p = keypoints[keypoints[:, 2] > 0, :2]
    x0, y0 = p.min(axis=0)
    x1, y1 = p.max(axis=0)
    pad = margin * max(x1 - x0, y1 - y0)
    return float(x0 - pad), float(y0 - pad), float(x1 + pad), float(y1 + pad)


def load_synth_shard(folder: str | Path) -> list[Person]:
    """The crops of one pre-rendered shard (``labels.npz``: ``keypoints (N, 24, 3)``, ``files``)."""
    folder = Path(folder)
    with np.load(folder / "labels.npz", allow_pickle=False) as labels:
        if list(labels["names"]) != list(KEYPOINT_NAMES):
            raise ValueError(f"{folder}: keypoint names differ from KEYPOINT_NAMES")
        keypoints, files = labels["keypoints"], labels["files"]
    people = []
    for kp, file in zip(keypoints, files, strict=False):
        kp = kp.copy()
        kp[kp[:, 2] == 0] = 0.0
        if (kp[:, 2] > 0).sum() < 2:
            continue
        people.append(Person(str(folder / str(file)), kp, keypoint_box(kp), "synth"))
    return people


def _background_patch(rng: np.random.Generator, backgrounds: list[np.ndarray], h: int, w: int) -> np.ndarray:
    bg = backgrounds[int(rng.integers(len(backgrounds)))]
    scale = max(h / bg.shape[0], w / bg.shape[1]) * rng.uniform(1.0, 2.0)
    bg = cv2.resize(bg, (max(w, int(bg.shape[1] * scale + 1)), max(h, int(bg.shape[0] * scale + 1))))
    y = int(rng.integers(0, bg.shape[0] - h + 1))
    x = int(rng.integers(0, bg.shape[1] - w + 1))
    return bg[y : y + h, x : x + w]


def augment(
    person: Person, rng: np.random.Generator, size: tuple[int, int], backgrounds: list[np.ndarray], train: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """One crop ``(H, W, 3) uint8`` and its keypoints ``(24, 3)`` in crop pixels (visibility 0
    where the point left the crop) for input ``size = (H, W)``. Training: box scale 1.0-1.5 x
    the 1.25 x box, centre shift, rotation, flips with left/right swap, half-body crops, colour,
    blur, noise, occluders from background photos, and background photo outside the image.
    ``train=False``: the benchmark's crop (the box enlarged 1.25 x, no change)."""
    image = person.rgb()
    kp = person.keypoints.copy()
    height, width = size
    box = person.box
    if train and rng.uniform() < 0.15:  # half body: the upper or the lower labelled joints
        upper = np.zeros(K, bool)
        upper[[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 17, 18]] = True
        part = upper if rng.uniform() < 0.5 else ~upper
        sel = kp.copy()
        sel[~part, 2] = 0
        if (sel[:, 2] > 0).sum() >= 3:
            box = keypoint_box(sel, 0.15)
    center, roi_size = roi_from_box(box, width / height, 1.25)
    angle = 0.0
    if train:
        roi_size = roi_size * rng.uniform(0.9, 1.45)
        center = center + rng.normal(0.0, 0.07, 2) * roi_size
        if rng.uniform() < 0.5:
            angle = float(np.clip(rng.normal(0.0, 25.0), -60, 60))
    matrix = roi_affine(center, roi_size, (height, width), angle)
    border = cv2.BORDER_CONSTANT
    crop = cv2.warpAffine(
        image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderMode=border, borderValue=(0, 0, 0)
    )
    if train and backgrounds:  # outside the photo: another photo, not a constant border
        inside = cv2.warpAffine(
            np.full(image.shape[:2], 255, np.uint8), matrix, (width, height), flags=cv2.INTER_NEAREST, borderValue=0
        )
        if (inside < 255).any():
            crop = np.where(inside[..., None] == 255, crop, _background_patch(rng, backgrounds, height, width))
    points = kp[:, :2] @ matrix[:, :2].T + matrix[:, 2]
    out = np.concatenate([points, kp[:, 2:]], axis=1).astype(np.float32)
    outside = (
        (points[:, 0] < -0.5) | (points[:, 0] > width - 0.5) | (points[:, 1] < -0.5) | (points[:, 1] > height - 0.5)
    )
    out[outside, 2] = 0
    if not train:
        return crop, out
    if rng.uniform() < 0.5:
        crop = crop[:, ::-1].copy()
        out[:, 0] = width - 1 - out[:, 0]
        out = out[FLIP]
    crop = _colour(crop, rng)
    if backgrounds and rng.uniform() < 0.4:
        crop = _occlude(crop, rng, backgrounds)
    out[out[:, 2] == 0, :2] = 0.0
    return crop, out


def _colour(crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    img = crop.astype(np.float32)
    if rng.uniform() < 0.8:
        img = img * rng.uniform(0.6, 1.4) + rng.uniform(-40, 40)
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * rng.uniform(0.3, 1.6)
        img = img * rng.uniform(0.85, 1.15, 3)
    if rng.uniform() < 0.1:
        img = np.repeat(img.mean(axis=2, keepdims=True), 3, axis=2)
    if rng.uniform() < 0.3:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.8))
    if rng.uniform() < 0.3:
        img = img + rng.normal(0.0, rng.uniform(3, 14), img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    if rng.uniform() < 0.3:
        ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 90))])
        img = cv2.imdecode(enc, cv2.IMREAD_UNCHANGED)
    return img


def _occlude(crop: np.ndarray, rng: np.random.Generator, backgrounds: list[np.ndarray]) -> np.ndarray:
    h, w = crop.shape[:2]
    for _ in range(int(rng.integers(1, 3))):
        oh, ow = int(h * rng.uniform(0.1, 0.4)), int(w * rng.uniform(0.1, 0.45))
        y, x = int(rng.integers(0, h - oh)), int(rng.integers(0, w - ow))
        patch = _background_patch(rng, backgrounds, oh, ow)
        crop[y : y + oh, x : x + ow] = patch
    return crop


def negative_crop(rng: np.random.Generator, size: tuple[int, int], backgrounds: list[np.ndarray]) -> np.ndarray:
    """A training crop ``(H, W, 3) uint8`` with nobody in it: a patch of a person-free
    photograph at a random scale, mirrored half the time, with the persons' colour changes
    and occluders. Its target is "no keypoint here" (a uniform heatmap), so that the peak
    confidence, and with it the tracker's person score, is low where there is no person."""
    height, width = size
    crop = np.ascontiguousarray(_background_patch(rng, backgrounds, height, width))
    if rng.uniform() < 0.5:
        crop = crop[:, ::-1].copy()
    crop = _colour(crop, rng)
    if rng.uniform() < 0.4:
        crop = _occlude(crop, rng, backgrounds)
    return crop


def load_backgrounds(root: str | Path, count: int = 80, seed: int = 0, skip: int = 0) -> list[np.ndarray]:
    """``count`` person-free photographs of ``backgrounds/`` (downscaled to 320 px long side),
    drawn in an order shuffled by ``seed``; ``skip`` passes over the first ones of that order
    (``skip=80`` gives photographs the default draw never uses)."""
    files = sorted(Path(root).glob("bg_*.jpg"))
    rng = np.random.default_rng(seed)
    out = []
    for f in rng.permutation(len(files))[skip : skip + count]:
        im = read_rgb(files[f])
        s = 320 / max(im.shape[:2])
        out.append(cv2.resize(im, (int(im.shape[1] * s), int(im.shape[0] * s)), interpolation=cv2.INTER_AREA))
    return out
