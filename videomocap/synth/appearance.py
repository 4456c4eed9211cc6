"""What a synthetic person and scene look like: skins, garments, hair, light, backgrounds.

Skins are the MakeHuman UV atlases in ``../shared/data/textures/skin`` (tinted for darker
tones: the atlases are light-skinned only); garments are painted on the body mesh per body
part (shirt, trousers or shorts, shoes, sleeve and leg lengths) with solid, striped, checked
or mottled colours, since no fabric photographs could be had (textures/README.md); hair covers
the scalp. Backgrounds are the person-free photographs of ``../shared/data/backgrounds``.
"""

from __future__ import annotations

import colorsys
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from videomocap.body import PART_NAMES, data_root
from videomocap.synth.render import Appearance

SKIN, TOP, BOTTOM, SHOES = 0, 1, 2, 3


@lru_cache(maxsize=8)
def _images(folder: Path, pattern: str) -> tuple[Path, ...]:
    files = tuple(sorted(folder.glob(pattern)))
    if not files:
        raise FileNotFoundError(f"no {pattern} images in {folder} (set VIDEOMOCAP_DATA)")
    return files


@lru_cache(maxsize=16)
def _read_rgb(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def skin_files() -> tuple[Path, ...]:
    return _images(data_root() / "textures" / "skin", "*.jpg")


def background_files() -> tuple[Path, ...]:
    return _images(data_root() / "backgrounds", "bg_*.jpg")


def load_image(path: Path) -> np.ndarray:
    """An RGB image ``(H, W, 3) uint8`` (cached: the same array for the same path)."""
    return _read_rgb(str(path))


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    # clothes are mostly muted: low saturation, mid value, with some bright ones
    h = rng.uniform(0.0, 1.0)
    s = rng.choice([rng.uniform(0.0, 0.25), rng.uniform(0.25, 0.9)], p=[0.5, 0.5])
    v = rng.uniform(0.12, 0.95)
    return np.array(colorsys.hsv_to_rgb(h, s, v))


def random_appearance(rng: np.random.Generator) -> Appearance:
    """A random outfit, skin tone, hair and light (camera-frame light direction)."""
    skin = load_image(skin_files()[int(rng.integers(len(skin_files())))])
    darkness = rng.beta(1.2, 1.8)
    tint = (1.0 - darkness) * np.ones(3) + darkness * np.array([0.42, 0.29, 0.22])
    tint *= rng.uniform(0.9, 1.1, size=3) ** 0.3
    rules = np.zeros((len(PART_NAMES), 4), dtype=np.float32)
    sleeve = rng.choice([-1.0, 0.35, 0.7, 1.6], p=[0.1, 0.35, 0.1, 0.45])  # on the humerus
    legs = rng.choice([0.45, 1.6], p=[0.25, 0.75])  # shorts or trousers (femur / tibia)
    shoes = rng.uniform() < 0.85
    for index, name in enumerate(PART_NAMES):
        garment, cut = SKIN, -1.0
        bare = name[1:] if name[0] in "lr" else name
        if name in ("lowerback", "upperback", "thorax") or bare == "clavicle":
            garment, cut = TOP, 2.0
        elif name == "lowerneck":
            garment, cut = TOP, rng.uniform(0.0, 0.4)
        elif bare == "humerus" and sleeve > 0:
            garment, cut = TOP, min(sleeve, 2.0)
        elif bare in ("radius", "wrist") and sleeve > 1.0:
            garment, cut = TOP, 0.95 if bare == "wrist" else 2.0
        elif name == "root" or bare == "hipjoint":
            garment, cut = BOTTOM, 2.0
        elif bare == "femur":
            garment, cut = BOTTOM, 2.0 if legs > 1.0 else legs
        elif bare == "tibia" and legs > 1.0:
            garment, cut = BOTTOM, 2.0
        elif bare in ("foot", "toes") and shoes:
            garment, cut = SHOES, 2.0
        rules[index, :2] = garment, cut
        # garment proxies (suits, shoes) take their part's garment colour
        rules[index, 3] = SHOES if bare in ("foot", "toes") else BOTTOM if (
            name == "root" or bare in ("hipjoint", "femur", "tibia")) else TOP
        if name in ("root", "lowerback", "upperback") or bare == "hipjoint":
            rules[index, 2] = 1.0  # split by the waist line
        elif name in ("thorax", "lowerneck") or bare == "clavicle":
            rules[index, 2] = 2.0  # split by the collar line
    colour_a = np.stack([np.zeros(3)] + [_random_colour(rng) for _ in range(3)])
    colour_b = np.stack([np.zeros(3)] + [np.clip(c * rng.uniform(0.3, 1.6) + rng.normal(0, 0.1, 3), 0, 1)
                                         for c in colour_a[1:]])
    pattern = np.stack([np.zeros(2)] + [np.array([rng.choice([0, 1, 2, 3], p=[0.55, 0.2, 0.1, 0.15]),
                                                  rng.uniform(0.01, 0.08)]) for _ in range(3)])
    hair = np.array(colorsys.hsv_to_rgb(rng.uniform(0.03, 0.12), rng.uniform(0.3, 0.8), rng.uniform(0.04, 0.6)))
    light = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-1.0, 0.3), -rng.uniform(0.3, 1.0)])
    kelvin = rng.uniform(-1.0, 1.0)  # warm .. cool
    light_colour = np.array([1.0 + 0.12 * -kelvin, 1.0, 1.0 + 0.12 * kelvin]) * rng.uniform(0.75, 1.25)
    return Appearance(
        skin=skin, skin_tint=tint, rules=rules, colour_a=colour_a, colour_b=colour_b, pattern=pattern,
        hair_colour=hair, hair_on=bool(rng.uniform() < 0.9), light_dir=light / np.linalg.norm(light),
        light_colour=light_colour, ambient=float(rng.uniform(0.25, 0.6)), waist=float(rng.uniform(0.1, 0.22)),
        collar=float(rng.uniform(0.52, 0.6)),
    )


def random_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A random crop of a random background photograph, resized to ``(height, width, 3) uint8``,
    maybe flipped and recoloured."""
    files = background_files()
    image = load_image(files[int(rng.integers(len(files)))])
    h, w = image.shape[:2]
    aspect = width / height
    scale = rng.uniform(0.5, 1.0)
    ch = int(max(16, min(h, w / aspect) * scale))
    cw = int(max(16, min(w, ch * aspect)))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    crop = cv2.resize(image[y0:y0 + ch, x0:x0 + cw], (width, height), interpolation=cv2.INTER_AREA)
    if rng.uniform() < 0.5:
        crop = crop[:, ::-1]
    gain = rng.uniform(0.7, 1.2, size=3) ** 0.3 * rng.uniform(0.7, 1.2)
    return np.clip(crop * gain, 0, 255).astype(np.uint8)


def random_occluder(rng: np.random.Generator, width: int, height: int, box: tuple[float, float, float, float]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """An occluding shape over part of the person box ``(x0, y0, x1, y1)`` pixels: returns its
    mask ``(H, W) bool`` and its texture ``(H, W, 3) uint8`` (a patch of a background photo)."""
    x0, y0, x1, y1 = box
    bw, bh = max(x1 - x0, 4.0), max(y1 - y0, 4.0)
    cx, cy = rng.uniform(x0, x1), rng.uniform(y0, y1)
    sx, sy = bw * rng.uniform(0.1, 0.45), bh * rng.uniform(0.1, 0.35)
    mask = np.zeros((height, width), np.uint8)
    if rng.uniform() < 0.5:
        cv2.rectangle(mask, (int(cx - sx), int(cy - sy)), (int(cx + sx), int(cy + sy)), 1, -1)
    else:
        cv2.ellipse(mask, (int(cx), int(cy)), (int(sx), int(sy)), float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask.astype(bool), random_background(rng, width, height)
