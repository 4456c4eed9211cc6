"""The skinned body on a Skeleton: the MakeHuman hm08 mesh posed by any CMU ASF skeleton.

``Body.from_skeleton(skel, shape=Shape(...))`` fits the MakeHuman base mesh (CC0, in
``../shared/data/body``) to a CMU ASF skeleton: each ASF bone takes the vertices that the MPFB
``cmu_mb`` rig weights to it (``asf_name_map.json``), rotated from the mesh's A-pose direction to
the ASF rest direction and stretched along the bone to the ASF length (across the bone the mesh
keeps its girth, scaled by one factor for the whole body). Linear blend skinning with four
weights per vertex then poses it with the skeleton's own rotations, so for a vertex ``v`` of
the ASF-rest body held by bone ``k`` alone, ``v' = R_k (v - rest_start_k) + start_k`` with
``R_k`` and ``start_k`` (the parent's end point) from ``skeleton.fk``: the mesh follows the ASF
forward kinematics exactly.

What it gives (all metres, CMU world frame, Y up):

* ``body.skin(dofs) -> (T, V, 3)`` the surface (the 13,380 vertices of the mesh's ``body``
  group and the eyeballs; ``body.faces`` ``(F, 3)`` triangles), ``body.bone_transforms(dofs) -> (T, J, 3, 4)``;
* ``body.landmarks(dofs) -> (T, 24, 3)`` the keypoints of DESIGN.md "Keypoints"
  (``KEYPOINT_NAMES``), each defined once on the mesh (joint cubes, face and foot vertices);
* ``body.capsules(dofs) -> (T, C, 2, 3)`` end points of a capsule proxy, radii
  ``body.capsule_radii (C,)`` and owners ``body.capsule_bones (C,)``, for fast depth fitting;
* ``body.part_labels (V,)`` one body part per vertex (``PART_NAMES``: the 31 CMU bones, the
  vertex's largest skinning weight), as the renderers colour them.

Mapping notes (checked against rest poses, see tests/test_body.py): the CMU forearm is two ASF
bones, ``lradius`` (elbow flexion) and ``lwrist`` (its only dof ``ry`` is the forearm twist
about the bone), so the rig's forearm vertices are split between them along the forearm and
the wrist flexion (``lhand``) sits at the mesh wrist. The leaf-ish bones whose ASF lengths do
not describe the mesh segment (``head``, toes, hand, fingers, thumb) keep the mesh proportions
(``FREE_BONES``): their ends are the mesh's, not the ASF's.
"""

from __future__ import annotations

import gzip
import json
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from videomocap.skeleton import Skeleton, fk

KEYPOINT_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "neck", "head_top", "pelvis", "left_heel", "right_heel", "left_big_toe", "right_big_toe",
)  # DESIGN.md "Keypoints": COCO-17 order, then the seven extra points (24 in all)
# each keypoint's mirror image: the index of the same point with left and right exchanged
MIRROR_INDEX = np.array(
    [KEYPOINT_NAMES.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
     for n in KEYPOINT_NAMES]
)

# The 31 CMU ASF bones: the body-part labels of the renders (label i = PART_NAMES[i]).
PART_NAMES: tuple[str, ...] = (
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes",
    "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
    "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb",
)

# ASF bones whose ASF length does not describe the mesh segment: they keep mesh proportions.
FREE_BONES = frozenset({"head", "ltoes", "rtoes", "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb"})

N_BODY_VERTICES = 13380  # vertices 0..13379 are the skin (group "body"); the rest are helpers
# The rendered surface: the skin plus the eyeballs (helper-l-eye, helper-r-eye), which fill
# the skin's eye holes; every other helper (tongue, joint cubes, tights, hair...) stays hidden.
SURFACE_GROUPS = ("body", "helper-l-eye", "helper-r-eye")
SURFACE_VERTICES = np.r_[0:N_BODY_VERTICES, 14598:14742]
N_INFLUENCES = 4
SKIN, EYE, HAIR, CLOTH = 0, 1, 2, 3  # Body.materials
HAIR_STYLES = ("short02", "bob02", "ponytail01")  # MakeHuman hair proxies in body/proxies (CC0)
SUITS = ("male_worksuit01", "male_casualsuit02", "female_casualsuit01", "female_sportsuit01")
CLOTHES = (*SUITS, "shoes03")  # MakeHuman garment proxies (CC0)

# Keypoint tolerance (metres) behind the visible surface before a point counts as occluded:
# surface landmarks sit on the skin, joint centres inside a limb.
KEYPOINT_DEPTH_TOLERANCE: dict[str, float] = {
    "nose": 0.04, "left_eye": 0.05, "right_eye": 0.05, "left_ear": 0.05, "right_ear": 0.05,
    "head_top": 0.06, "neck": 0.12, "pelvis": 0.2, "left_heel": 0.06, "right_heel": 0.06,
    "left_big_toe": 0.05, "right_big_toe": 0.05,
    "left_hip": 0.16, "right_hip": 0.16, "left_shoulder": 0.12, "right_shoulder": 0.12,
    "left_knee": 0.1, "right_knee": 0.1, "left_elbow": 0.08, "right_elbow": 0.08,
    "left_wrist": 0.06, "right_wrist": 0.06, "left_ankle": 0.08, "right_ankle": 0.08,
}


def data_root() -> Path:
    """``$VIDEOMOCAP_DATA`` or ``../shared/data`` beside the repository (the shared assets)."""
    env = os.environ.get("VIDEOMOCAP_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def body_dir() -> Path:
    path = data_root() / "body"
    if not path.is_dir():
        raise FileNotFoundError(f"body assets not found: {path} (set VIDEOMOCAP_DATA)")
    return path


# ----------------------------------------------------------------------------------- the assets


@dataclass(frozen=True)
class MeshAssets:
    """The hm08 mesh as read from ``body/`` (metres, OBJ frame = CMU frame: Y up, faces +Z,
    +X the subject's left). Vertex indices are the mesh's own 0..19157."""

    vertices: np.ndarray  # (19158, 3) float64 metres
    uvs: np.ndarray  # (U, 2) float64
    faces: np.ndarray  # (F, 3) int: triangles of SURFACE_GROUPS, mesh vertex indices
    face_uvs: np.ndarray  # (F, 3) int: uv indices of the same corners
    groups: dict[str, np.ndarray]  # group name -> vertex indices (joint cubes: 8 each)
    rig_weights: dict[str, np.ndarray]  # rig bone -> (N, 2) [vertex, weight]
    rig: dict
    name_map: dict


def _read_text(path: Path) -> str:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as handle:
        return handle.read()


@lru_cache(maxsize=1)
def load_assets(root: str | None = None) -> MeshAssets:
    """Parse base.obj (keeping the mesh's own vertex indices), the cmu_mb rig and its weights."""
    folder = Path(root) if root else body_dir()
    vertices, uvs, faces, face_uvs = [], [], [], []
    groups: dict[str, set[int]] = {}
    group = None
    for line in _read_text(folder / "mesh" / "base.obj.gz").splitlines():
        if line.startswith("v "):
            vertices.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("vt "):
            uvs.append([float(x) for x in line.split()[1:3]])
        elif line.startswith("g "):
            group = line[2:].strip()
            groups.setdefault(group, set())
        elif line.startswith("f "):
            corners = [c.split("/") for c in line.split()[1:]]
            v = [int(c[0]) - 1 for c in corners]
            t = [int(c[1]) - 1 if len(c) > 1 and c[1] else 0 for c in corners]
            groups[group].update(v)
            if group in SURFACE_GROUPS:
                for i in range(1, len(v) - 1):  # fan the quads into triangles
                    faces.append([v[0], v[i], v[i + 1]])
                    face_uvs.append([t[0], t[i], t[i + 1]])
    weights_json = json.loads(_read_text(folder / "rigs" / "weights.cmu_mb.json.gz"))["weights"]
    return MeshAssets(
        vertices=np.asarray(vertices) * 0.1,  # decimetres -> metres
        uvs=np.asarray(uvs),
        faces=np.asarray(faces, dtype=np.int64),
        face_uvs=np.asarray(face_uvs, dtype=np.int64),
        groups={k: np.asarray(sorted(v), dtype=np.int64) for k, v in groups.items()},
        rig_weights={k: np.asarray(v, dtype=np.float64) for k, v in weights_json.items()},
        rig=json.loads(_read_text(folder / "rigs" / "rig.cmu_mb.json")),
        name_map=json.loads(_read_text(folder / "asf_name_map.json")),
    )


@lru_cache(maxsize=64)
def _target(name: str) -> tuple[np.ndarray, np.ndarray]:
    """A macro target: (indices (N,), offsets (N, 3) metres)."""
    path = body_dir() / "targets" / "macrodetails" / f"{name}.target.gz"
    rows = [line.split() for line in _read_text(path).splitlines() if line and not line.startswith("#")]
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    table = np.asarray(rows, dtype=np.float64)
    return table[:, 0].astype(np.int64), table[:, 1:4] * 0.1


# ----------------------------------------------------------------------------------- body shape


@dataclass(frozen=True)
class Shape:
    """MakeHuman macro sliders, each in [0, 1] (MakeHuman's scale; 0.5 = average).

    ``gender`` 0 female .. 1 male; ``age`` 0.5 = 25 years .. 1 = 90 (adults only here);
    ``muscle``, ``weight``; ``race`` shares (african, asian, caucasian) summing to 1. Height comes
    from the skeleton's bone lengths, not from a slider.
    """

    gender: float = 0.5
    age: float = 0.5
    muscle: float = 0.5
    weight: float = 0.5
    race: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)

    @classmethod
    def random(cls, rng: np.random.Generator) -> Shape:
        """A plausible adult: blended targets, never one at full weight by construction."""
        race = rng.dirichlet([0.7, 0.7, 0.7])
        return cls(
            gender=float(rng.uniform(0.0, 1.0)),
            age=float(rng.uniform(0.5, 0.85)),
            muscle=float(np.clip(rng.normal(0.5, 0.18), 0.05, 0.95)),
            weight=float(np.clip(rng.normal(0.5, 0.2), 0.1, 0.95)),
            race=(float(race[0]), float(race[1]), float(race[2])),
        )

    def target_weights(self) -> dict[str, float]:
        """Macro target name -> weight (macro.json's interpolation; products of components)."""
        gender = {"female": 1.0 - self.gender, "male": self.gender}
        age_t = float(np.clip((self.age - 0.5) / 0.5, 0.0, 1.0))
        age = {"young": 1.0 - age_t, "old": age_t}

        def three(value: float, stem: str) -> dict[str, float]:
            if value < 0.5:
                t = value / 0.5
                return {f"min{stem}": 1.0 - t, f"average{stem}": t}
            t = (value - 0.5) / 0.5
            return {f"average{stem}": 1.0 - t, f"max{stem}": t}

        muscle, weight = three(self.muscle, "muscle"), three(self.weight, "weight")
        out: dict[str, float] = {}
        for race_name, share in zip(("african", "asian", "caucasian"), self.race, strict=True):
            for g, wg in gender.items():
                for a, wa in age.items():
                    out[f"{race_name}-{g}-{a}"] = share * wg * wa
        for g, wg in gender.items():
            for a, wa in age.items():
                for m, wm in muscle.items():
                    for w, ww in weight.items():
                        out[f"universal-{g}-{a}-{m}-{w}"] = wg * wa * wm * ww
        return {k: v for k, v in out.items() if v > 1e-4}


def random_outfit(rng: np.random.Generator, shape: Shape) -> tuple[str | None, tuple[str, ...]]:
    """A random ``(hair, clothes)`` for ``Body.from_skeleton``: hair or none (1 in 4), a suit
    half the time (mostly of the shape's gender), shoes 3 times in 5."""
    hair = [None, *HAIR_STYLES][int(rng.integers(len(HAIR_STYLES) + 1))]
    clothes: list[str] = []
    if rng.uniform() < 0.5:
        female = rng.uniform() < (0.85 if shape.gender < 0.5 else 0.15)
        pool = [s for s in SUITS if s.startswith("female") == female]
        clothes.append(pool[int(rng.integers(len(pool)))])
    if rng.uniform() < 0.6:
        clothes.append("shoes03")
    return hair, tuple(clothes)


def shaped_vertices(shape: Shape, assets: MeshAssets | None = None) -> np.ndarray:
    """All 19,158 mesh vertices with the macro targets applied, ``(V, 3)`` metres, A-pose."""
    assets = assets or load_assets()
    vertices = assets.vertices.copy()
    for name, weight in shape.target_weights().items():
        index, offset = _target(name)
        vertices[index] += weight * offset  # a target lists each vertex once
    return vertices


# ------------------------------------------------------------------------- rig -> ASF segments


def _cube(assets: MeshAssets, vertices: np.ndarray, name: str) -> np.ndarray:
    return vertices[assets.groups[name]].mean(axis=0)


def _endpoint(assets: MeshAssets, vertices: np.ndarray, spec: dict) -> np.ndarray:
    if spec["strategy"] == "CUBE":
        return _cube(assets, vertices, spec["cube_name"])
    if spec["strategy"] == "MEAN":
        return vertices[spec["vertex_indices"]].mean(axis=0)
    return vertices[spec["vertex_index"]]


def _rig_joints(assets: MeshAssets, vertices: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Rig bone -> (head, tail) on the (shaped) mesh, metres, OBJ frame."""
    return {
        bone: (_endpoint(assets, vertices, spec["head"]), _endpoint(assets, vertices, spec["tail"]))
        for bone, spec in assets.rig.items()
    }


SPINE = ("lowerback", "upperback", "thorax", "lowerneck", "upperneck")


def _along_polyline(points: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Points at arc-length ``fractions`` (K,) in [0, 1] of the polyline ``points (N, 3)``."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)]) / max(steps.sum(), 1e-12)
    return np.stack([np.interp(fractions, arc, points[:, i]) for i in range(3)], axis=1)


def _mesh_segments(assets: MeshAssets, vertices: np.ndarray, forearm_split: dict[str, float],
                   spine_fractions: np.ndarray | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """ASF bone -> (start, end) of the mesh segment that bone spans, metres, mesh A-pose.

    A child's start is its ASF parent's end on the mesh, so that segments chain as ASF bones do
    (the rig's LowerBack and clavicle pivots differ from the ASF's; see asf_name_map.json).
    The five spine and neck bones split the mesh's pelvis-to-skull-base polyline at
    ``spine_fractions`` (5,) (cumulative ASF length fractions; default: the rig's own joints):
    CMU's thorax ends at the upper chest and its neck is twice the rig's, so matching the rig
    joints one to one would squash the torso and stretch the neck.
    """
    rig = _rig_joints(assets, vertices)
    pelvis = rig["Hips"][0]
    seg: dict[str, tuple[np.ndarray, np.ndarray]] = {"root": (pelvis, pelvis)}
    for s, side in (("l", "Left"), ("r", "Right")):
        hip = rig[f"{s.upper()}HipJoint"][1]
        knee, ankle = rig[f"{side}Leg"][0], rig[f"{side}Leg"][1]
        toe = rig[f"{side}Foot"][1]
        seg[f"{s}hipjoint"] = (pelvis, hip)
        seg[f"{s}femur"] = (hip, knee)
        seg[f"{s}tibia"] = (knee, ankle)
        seg[f"{s}foot"] = (ankle, toe)
        seg[f"{s}toes"] = (toe, rig[f"{side}ToeBase"][1])
        shoulder, elbow = rig[f"{side}Arm"][0], rig[f"{side}Arm"][1]
        wrist = rig[f"{side}ForeArm"][1]
        split = elbow + forearm_split[s] * (wrist - elbow)
        knuckle = rig[f"{side}FingerBase"][1]
        seg[f"{s}clavicle"] = (rig["Spine1"][1], shoulder)
        seg[f"{s}humerus"] = (shoulder, elbow)
        seg[f"{s}radius"] = (elbow, split)
        seg[f"{s}wrist"] = (split, wrist)
        seg[f"{s}hand"] = (wrist, knuckle)
        seg[f"{s}fingers"] = (knuckle, rig[f"{side}HandFinger1"][1])
        thumb = "LThumb" if s == "l" else "RThumb"
        seg[f"{s}thumb"] = (wrist, rig[thumb][1])
    chain = np.array([pelvis, rig["Hips"][1], rig["LowerBack"][1], rig["Spine"][1], rig["Spine1"][1],
                      rig["Neck"][1], rig["Neck1"][1]])
    if spine_fractions is None:
        nodes = chain[[0, 2, 3, 4, 5, 6]]
    else:
        nodes = np.concatenate([chain[:1], _along_polyline(chain, np.asarray(spine_fractions))])
    for i, name in enumerate(SPINE):
        seg[name] = (nodes[i], nodes[i + 1])
    for s in "lr":  # clavicles start where the thorax ends
        seg[f"{s}clavicle"] = (nodes[3], seg[f"{s}clavicle"][1])
    seg["head"] = (nodes[5], rig["Head"][1])
    return seg


def _asf_weights(assets: MeshAssets, vertices: np.ndarray, forearm_split: dict[str, float]) -> np.ndarray:
    """Dense skinning weights ``(19158, 31)`` over PART_NAMES, rows summing to 1.

    The rig's forearm weight is shared between ``*radius`` (proximal) and ``*wrist`` (distal)
    with a smooth ramp at the ASF split point; hand and palm go to ``*hand``.
    """
    n = len(assets.vertices)
    weights = np.zeros((n, len(PART_NAMES)))
    column = {name: i for i, name in enumerate(PART_NAMES)}
    rig = _rig_joints(assets, vertices)
    rig_to_asf = {bone: entry["asf"] for bone, entry in assets.name_map["cmu_mb"].items()}
    for bone, table in assets.rig_weights.items():
        index, w = table[:, 0].astype(np.int64), table[:, 1]
        asf = rig_to_asf[bone]
        if asf in ("lradius", "rradius"):
            s = asf[0]
            elbow, wrist = rig[bone]
            axis = wrist - elbow
            t = (vertices[index] - elbow) @ axis / (axis @ axis)
            distal = np.clip((t - forearm_split[s]) / 0.3 + 0.5, 0.0, 1.0)
            np.add.at(weights[:, column[f"{s}radius"]], index, w * (1.0 - distal))
            np.add.at(weights[:, column[f"{s}wrist"]], index, w * distal)
        elif asf in ("lwrist", "rwrist"):  # the rig's wrist->palm bone: part of the ASF hand
            np.add.at(weights[:, column[f"{asf[0]}hand"]], index, w)
        else:
            np.add.at(weights[:, column[asf]], index, w)
    return weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)


def _top_influences(weights: np.ndarray, k: int = N_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights per row, renormalised: (indices (V, k) int32, weights (V, k))."""
    index = np.argpartition(-weights, k - 1, axis=1)[:, :k]
    top = np.take_along_axis(weights, index, axis=1)
    order = np.argsort(-top, axis=1)  # largest first
    index, top = np.take_along_axis(index, order, axis=1), np.take_along_axis(top, order, axis=1)
    return index.astype(np.int32), top / top.sum(axis=1, keepdims=True)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (3, 3)."""
    v, c = np.cross(a, b), float(a @ b)
    if c < -0.999999:  # opposite: half turn about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals ``(V, 3)`` of a triangle mesh (unit; zero for unused vertices)."""
    tri = vertices[faces]
    face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.stack([
        sum(np.bincount(faces[:, corner], face_normals[:, axis], minlength=len(vertices)) for corner in range(3))
        for axis in range(3)], axis=1)
    return normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)


# ------------------------------------------------------------------------------------ landmarks


# Joint-centre keypoints ride rigidly on the ASF bone that ends there (the joint cubes' own rig
# weights follow the rig's pivots, not the ASF segments); surface points use the skin weights.
LANDMARK_BONES: dict[str, str] = {
    "neck": "upperneck", "pelvis": "root",
    "left_shoulder": "lclavicle", "right_shoulder": "rclavicle",
    "left_elbow": "lhumerus", "right_elbow": "rhumerus",
    "left_wrist": "lwrist", "right_wrist": "rwrist",
    "left_hip": "lhipjoint", "right_hip": "rhipjoint",
    "left_knee": "lfemur", "right_knee": "rfemur",
    "left_ankle": "ltibia", "right_ankle": "rtibia",
    "left_big_toe": "ltoes", "right_big_toe": "rtoes",
}


def _landmark_table(assets: MeshAssets, vertices: np.ndarray) -> dict[str, dict[int, float]]:
    """Keypoint name -> {mesh vertex: coefficient}: a fixed weighted mean of mesh vertices."""
    body25 = assets.name_map["openpose_body25"]["keypoints"]

    def mean(indices) -> dict[int, float]:
        indices = [int(i) for i in indices]
        return {i: 1.0 / len(indices) for i in indices}

    def spec(name: str) -> dict[int, float]:
        position = body25[name]["position"]
        if position["strategy"] == "CUBE":
            return mean(assets.groups[position["cube_name"]])
        return mean(position["vertex_indices"])

    def cube(name: str) -> dict[int, float]:
        return mean(assets.groups[name])

    # head_top: the crown, the highest skin vertices of the raw mesh near the midline
    skin = vertices[:N_BODY_VERTICES]
    near_mid = np.flatnonzero(np.abs(skin[:, 0]) < 0.02)
    crown = near_mid[np.argsort(-skin[near_mid, 1])[:6]]
    table = {
        "nose": spec("Nose"), "left_eye": spec("LEye"), "right_eye": spec("REye"),
        "left_ear": spec("LEar"), "right_ear": spec("REar"),
        # under the chin: halfway from mid-neck (rig Neck tail) to the skull-base joint cube
        "neck": {**{i: 0.5 * c for i, c in cube("joint-head").items()}, 246: 0.25, 8263: 0.25},
        "head_top": mean(crown),
        "left_heel": spec("LHeel"), "right_heel": spec("RHeel"),
        "left_big_toe": spec("LBigToe"), "right_big_toe": spec("RBigToe"),
    }
    for side, s in (("left", "l"), ("right", "r")):
        table[f"{side}_shoulder"] = cube(f"joint-{s}-shoulder")
        table[f"{side}_elbow"] = cube(f"joint-{s}-elbow")
        table[f"{side}_wrist"] = cube(f"joint-{s}-hand")
        table[f"{side}_hip"] = cube(f"joint-{s}-upper-leg")
        table[f"{side}_knee"] = cube(f"joint-{s}-knee")
        table[f"{side}_ankle"] = cube(f"joint-{s}-ankle")
    pelvis = {i: 0.5 * c for i, c in table["left_hip"].items()}
    pelvis.update({i: 0.5 * c for i, c in table["right_hip"].items()})
    table["pelvis"] = pelvis
    return {name: table[name] for name in KEYPOINT_NAMES}


# ------------------------------------------------------------------------------------- the body


@dataclass(frozen=True, eq=False)
class Body:
    """A skinned body fitted to one Skeleton (build with ``Body.from_skeleton``).

    Arrays (metres, CMU world frame unless said):

    * ``bind_vertices (V, 3)``: the skin vertices in the mesh's own A-pose (what the bone
      transforms act on), ``bind_normals (V, 3)``;
    * ``faces (F, 3)`` int triangles over the V = 13,524 surface vertices (``SURFACE_VERTICES``
      of the mesh: the skin, then the eyeballs); ``face_uvs (F, 3)`` into
      ``uvs (U, 2)`` (texture coordinates, v up);
    * ``influences (V, 4)`` int indices into ``skeleton.names`` and ``influence_weights (V, 4)``
      (summing to 1); ``part_labels (V,)`` int index into ``PART_NAMES``; ``materials (V,)``
      ``SKIN``, ``EYE`` or ``HAIR`` (a hair proxy's vertices come after the eyes);
    * ``bind (J, 3, 4)``: per bone ``[A_k S_k | -A_k S_k mesh_start_k]``, the map from mesh
      A-pose to the bone's ASF rest frame (relative to its start); ``segment_vectors (J, 3)``
      the mesh segment of each bone after that map (``= length_k direction_k`` unless free).
    """

    skeleton: Skeleton
    shape: Shape
    bind_vertices: np.ndarray
    bind_normals: np.ndarray
    faces: np.ndarray
    face_uvs: np.ndarray
    uvs: np.ndarray
    influences: np.ndarray
    influence_weights: np.ndarray
    part_labels: np.ndarray
    bind: np.ndarray
    segment_vectors: np.ndarray
    landmark_weights: np.ndarray  # (K, J, 4): homogeneous bind-space landmark per bone
    capsule_bones: np.ndarray  # (C,) int joint index
    capsule_local: np.ndarray  # (C, 2, 4) homogeneous bind-space end points
    capsule_radii: np.ndarray  # (C,) metres
    girth_scale: float
    materials: np.ndarray  # (V,) int: SKIN, EYE, HAIR or CLOTH
    hair: str | None  # HAIR_STYLES name or None
    clothes: tuple[str, ...]  # CLOTHES names
    bone_along: np.ndarray = field(repr=False)  # (V,) position along the vertex's part, 0..1

    @classmethod
    def from_skeleton(cls, skeleton: Skeleton, shape: Shape | None = None, hair: str | None = None,
                      clothes: tuple[str, ...] = ()) -> Body:
        """Fit the MakeHuman mesh with ``shape`` (default: MakeHuman's average human) to
        ``skeleton`` (any CMU ASF skeleton, any bone lengths), with a ``hair`` proxy from
        ``HAIR_STYLES`` and garment proxies from ``CLOTHES`` (appended to the surface,
        ``materials`` HAIR / CLOTH; the skin faces under a garment are dropped). Raises
        ``ValueError`` if the skeleton lacks one of the 31 CMU bones or a style is unknown."""
        if hair is not None and hair not in HAIR_STYLES:
            raise ValueError(f"unknown hair style {hair!r}; choose from {HAIR_STYLES}")
        for name in clothes:
            if name not in CLOTHES:
                raise ValueError(f"unknown garment {name!r}; choose from {CLOTHES}")
        shape = shape or Shape()
        missing = [name for name in PART_NAMES if name not in skeleton.names]
        if missing:
            raise ValueError(f"skeleton lacks CMU bones {missing}; the body needs all 31 of {PART_NAMES}")
        assets = load_assets()
        vertices = shaped_vertices(shape, assets)
        split = {}
        for s in "lr":
            radius = skeleton.lengths[skeleton.index(f"{s}radius")]
            wrist = skeleton.lengths[skeleton.index(f"{s}wrist")]
            split[s] = float(radius / max(radius + wrist, 1e-9))
        spine = np.array([skeleton.lengths[skeleton.index(name)] for name in SPINE])
        segments = _mesh_segments(assets, vertices, split, np.cumsum(spine) / spine.sum())
        joints = [skeleton.index(name) for name in PART_NAMES]  # PART_NAMES column -> joint index

        # one girth factor for the whole body: ASF over mesh length of legs and spine
        core = ("lfemur", "ltibia", "rfemur", "rtibia", "lowerback", "upperback", "thorax")
        asf_core = sum(skeleton.lengths[skeleton.index(b)] for b in core)
        mesh_core = sum(np.linalg.norm(segments[b][1] - segments[b][0]) for b in core)
        girth = float(asf_core / mesh_core)

        n_joints = skeleton.n_joints
        bind = np.zeros((n_joints, 3, 4))
        bind[:, :, :3] = np.eye(3) * girth
        segment_vectors = np.zeros((n_joints, 3))
        for name in PART_NAMES:
            j = skeleton.index(name)
            start, end = segments[name]
            vector = end - start
            mesh_length = float(np.linalg.norm(vector))
            if name == "root" or mesh_length < 1e-6:
                linear = np.eye(3) * girth
            else:
                u = vector / mesh_length
                rotate = _rotation_between(u, skeleton.directions[j])
                along = girth if name in FREE_BONES else float(skeleton.lengths[j]) / mesh_length
                linear = rotate @ (girth * np.eye(3) + (along - girth) * np.outer(u, u))
            bind[j, :, :3] = linear
            bind[j, :, 3] = -linear @ start
            segment_vectors[j] = linear @ vector

        dense = _asf_weights(assets, vertices, split)
        skin_vertices = vertices[SURFACE_VERTICES]
        remap = np.full(len(vertices), -1, dtype=np.int64)
        remap[SURFACE_VERTICES] = np.arange(len(SURFACE_VERTICES))
        faces, face_uvs, uvs = remap[assets.faces], assets.face_uvs, assets.uvs
        skin_dense = dense[SURFACE_VERTICES]
        materials = np.where(np.arange(len(skin_vertices)) < N_BODY_VERTICES, SKIN, EYE)
        proxies = [(name, CLOTH) for name in clothes] + ([(hair, HAIR)] if hair else [])
        hidden = np.zeros(len(vertices), bool)
        for name, material in proxies:
            p_vertices, p_faces, p_uvs, p_face_uvs, p_dense, p_hidden = _fit_proxy(name, vertices, dense)
            hidden[p_hidden] = True
            faces = np.concatenate([faces, p_faces + len(skin_vertices)])
            face_uvs = np.concatenate([face_uvs, p_face_uvs + len(uvs)])
            uvs = np.concatenate([uvs, p_uvs])
            skin_vertices = np.concatenate([skin_vertices, p_vertices])
            skin_dense = np.concatenate([skin_dense, p_dense])
            materials = np.concatenate([materials, np.full(len(p_vertices), material)])
        if hidden.any():  # skin faces under a garment go (the garment's delete_verts)
            n_mesh = len(assets.faces)
            keep = np.ones(len(faces), bool)
            keep[:n_mesh] = ~hidden[assets.faces].any(axis=1)
            faces, face_uvs = faces[keep], face_uvs[keep]
        columns, top = _top_influences(skin_dense)
        influences = np.asarray(joints, dtype=np.int32)[columns]
        part_labels = np.argmax(skin_dense, axis=1)

        # landmarks as homogeneous bind-space points per bone (LBS is linear in the vertex)
        cols, tw = _top_influences(dense)
        landmark_weights = np.zeros((len(KEYPOINT_NAMES), n_joints, 4))
        for k, (name, coefficients) in enumerate(_landmark_table(assets, assets.vertices).items()):
            for vertex, c in coefficients.items():
                influences_v = zip(cols[vertex], tw[vertex], strict=True)
                if name == "pelvis":  # the midpoint of the two hip centres, each on its hip bone
                    side = "lhipjoint" if vertex in assets.groups["joint-l-upper-leg"] else "rhipjoint"
                    influences_v = [(PART_NAMES.index(side), 1.0)]
                elif name in LANDMARK_BONES:
                    influences_v = [(PART_NAMES.index(LANDMARK_BONES[name]), 1.0)]
                for col, w in influences_v:
                    landmark_weights[k, joints[col], :3] += c * w * vertices[vertex]
                    landmark_weights[k, joints[col], 3] += c * w

        normals = _vertex_normals(skin_vertices, faces)
        # position along each vertex's part segment, 0 at its start, 1 at its end (for garments)
        starts = np.array([segments[name][0] for name in PART_NAMES])
        vectors = np.array([segments[name][1] - segments[name][0] for name in PART_NAMES])
        d = vectors[part_labels]
        along = np.einsum("vi,vi->v", skin_vertices - starts[part_labels], d) / np.maximum(
            np.einsum("vi,vi->v", d, d), 1e-12)

        body = cls(
            skeleton=skeleton, shape=shape, bind_vertices=skin_vertices, bind_normals=normals,
            faces=faces, face_uvs=face_uvs, uvs=uvs, influences=influences, materials=materials, hair=hair,
            clothes=tuple(clothes),
            influence_weights=top, part_labels=part_labels, bind=bind, segment_vectors=segment_vectors,
            landmark_weights=landmark_weights, capsule_bones=np.zeros(0, dtype=np.int64),
            capsule_local=np.zeros((0, 2, 4)), capsule_radii=np.zeros(0), girth_scale=girth,
            bone_along=np.clip(along, -0.5, 1.5),
        )
        bones, local, radii = _fit_capsules(body, joints)
        object.__setattr__(body, "capsule_bones", bones)
        object.__setattr__(body, "capsule_local", local)
        object.__setattr__(body, "capsule_radii", radii)
        return body

    # ------------------------------------------------------------------------------- posing

    def bone_transforms(self, dofs: np.ndarray) -> np.ndarray:
        """Per-bone skinning transforms ``(..., J, 3, 4)`` for dofs ``(..., D)``: a bind-space
        point ``p`` (mesh A-pose, metres) held by bone ``k`` goes to ``T_k [p; 1]`` (world)."""
        dofs = np.asarray(dofs, dtype=np.float64)
        positions, rotations = fk(self.skeleton, dofs)
        linear = rotations @ self.bind[:, :, :3]  # (..., J, 3, 3)
        starts = self.bone_starts(positions, rotations)
        translation = starts + np.einsum("...jab,jb->...ja", rotations, self.bind[:, :, 3])
        return np.concatenate([linear, translation[..., None]], axis=-1)

    def bone_starts(self, positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """Start point of every bone ``(..., J, 3)``: the root position, else the parent's end
        on this body (the ASF end point, except below a FREE bone: the mesh's own end)."""
        skeleton = self.skeleton
        ends = np.empty_like(positions)
        starts = np.empty_like(positions)
        free = {skeleton.index(name) for name in FREE_BONES}
        for j, parent in enumerate(skeleton.parents):
            if parent < 0:
                starts[..., j, :] = positions[..., j, :]
                ends[..., j, :] = positions[..., j, :]
                continue
            starts[..., j, :] = ends[..., parent, :]
            if j in free:
                ends[..., j, :] = starts[..., j, :] + rotations[..., j, :, :] @ self.segment_vectors[j]
            else:
                ends[..., j, :] = starts[..., j, :] + positions[..., j, :] - positions[..., parent, :]
        return starts

    def skin(self, dofs: np.ndarray) -> np.ndarray:
        """Skin vertices ``(T, V, 3)`` metres, world frame, for dofs ``(T, D)`` (``(V, 3)`` for
        ``(D,)``): linear blend skinning, four weights per vertex."""
        transforms = self.bone_transforms(dofs)  # (..., J, 3, 4)
        batch = transforms.shape[:-3]
        blended = (self.dense_weights @ transforms.reshape(*batch, -1, 12)).reshape(*batch, -1, 3, 4)
        return np.einsum("...vcd,vd->...vc", blended[..., :3], self.bind_vertices) + blended[..., 3]

    @property
    def dense_weights(self) -> np.ndarray:
        """The skinning weights as a dense ``(V, J)`` matrix (four non-zeros per row)."""
        cached = self.__dict__.get("_dense_weights")
        if cached is None:
            cached = np.zeros((len(self.bind_vertices), self.skeleton.n_joints))
            np.put_along_axis(cached, self.influences.astype(np.int64), self.influence_weights, axis=1)
            object.__setattr__(self, "_dense_weights", cached)
        return cached

    def landmarks(self, dofs: np.ndarray) -> np.ndarray:
        """The 24 keypoints ``(T, 24, 3)`` metres, world frame, in ``KEYPOINT_NAMES`` order."""
        transforms = self.bone_transforms(dofs)
        return np.einsum("...jcd,kjd->...kc", transforms, self.landmark_weights)

    def capsules(self, dofs: np.ndarray) -> np.ndarray:
        """Capsule end points ``(T, C, 2, 3)`` metres, world frame; radii ``self.capsule_radii``
        ``(C,)``; ``self.capsule_bones (C,)`` the joint index that carries each one."""
        transforms = self.bone_transforms(dofs)[..., self.capsule_bones, :, :]  # (..., C, 3, 4)
        return np.einsum("...cxd,ced->...cex", transforms, self.capsule_local)

    def rest_vertices(self) -> np.ndarray:
        """Skin vertices in the skeleton's rest pose (all dofs zero), ``(V, 3)`` metres."""
        return self.skin(np.zeros(self.skeleton.n_dofs))


@lru_cache(maxsize=16)
def _proxy_file(name: str) -> tuple:
    """Parsed ``.mhclo`` + ``.obj`` of a proxy: (refs (N, 3), coefs (N, 3), offsets (N, 3),
    scales {axis: (v1, v2, factor)}, triangles (F, 3), uvs (U, 2), face uvs (F, 3), hidden (M,))."""
    folder = body_dir() / "proxies" / name
    refs, coefs, offsets, scales, in_verts, deleted, in_delete = [], [], [], {}, False, [], False
    for line in _read_text(folder / f"{name}.mhclo.gz").splitlines():
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        if words[0] in ("x_scale", "y_scale", "z_scale"):
            scales[words[0][0]] = (int(words[1]), int(words[2]), float(words[3]))
        elif words[0] == "verts":
            in_verts = True
        elif in_verts and len(words) == 9:
            refs.append([int(w) for w in words[:3]])
            coefs.append([float(w) for w in words[3:6]])
            offsets.append([float(w) for w in words[6:9]])
        elif in_verts and len(words) == 1 and words[0].lstrip("-").isdigit():
            refs.append([int(words[0])] * 3)
            coefs.append([1.0, 0.0, 0.0])
            offsets.append([0.0, 0.0, 0.0])
        elif words[0] == "delete_verts":  # base vertices hidden under the garment: "a - b" ranges
            in_verts, in_delete = False, True
        elif in_delete and words[0].isdigit():
            for token in line.replace(" - ", "-").split():
                first, _, last = token.partition("-")
                deleted.extend(range(int(first), int(last or first) + 1))
    uvs, faces, face_uvs = [], [], []
    for line in _read_text(folder / f"{name}.obj.gz").splitlines():
        if line.startswith("vt "):
            uvs.append([float(x) for x in line.split()[1:3]])
        elif line.startswith("f "):
            corners = [c.split("/") for c in line.split()[1:]]
            v = [int(c[0]) - 1 for c in corners]
            t = [int(c[1]) - 1 if len(c) > 1 and c[1] else 0 for c in corners]
            for i in range(1, len(v) - 1):
                faces.append([v[0], v[i], v[i + 1]])
                face_uvs.append([t[0], t[i], t[i + 1]])
    return (np.asarray(refs), np.asarray(coefs), np.asarray(offsets), scales, np.asarray(faces),
            np.asarray(uvs) if uvs else np.zeros((1, 2)), np.asarray(face_uvs), np.asarray(deleted, dtype=np.int64))


def _fit_proxy(name: str, vertices: np.ndarray, dense: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A MakeHuman proxy fitted to the (shaped) mesh by its ``.mhclo``: each proxy vertex is
    ``sum w_i V[v_i] + offset * s`` (s: the mesh's extent between the ``*_scale`` reference
    vertices over the factor), skinned with the same blend of the base weights. Returns
    (vertices (N, 3) m, triangles (F, 3), uvs (U, 2), face uvs (F, 3), weights (N, J), the
    base vertices it hides (M,))."""
    refs, coefs, offsets, scales, faces, uvs, face_uvs, deleted = _proxy_file(name)
    s = np.array([abs(vertices[scales[a][0], i] - vertices[scales[a][1], i]) / scales[a][2]
                  for i, a in enumerate("xyz")])  # offsets are in mesh units: offset * (extent in m / factor) is metres
    fitted = np.einsum("nk,nki->ni", coefs, vertices[refs]) + offsets * s
    weights = np.maximum(np.einsum("nk,nkj->nj", coefs, dense[refs]), 0.0)
    weights /= weights.sum(axis=1, keepdims=True)
    return fitted, faces, uvs, face_uvs, weights, deleted


def _fit_capsules(body: Body, joints: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capsules per part in bind space: PCA axis of the part's vertices, the 5-95 % span along
    it and the median distance from it; torso and pelvis parts split into left and right."""
    rest = body.bind_vertices
    bones, local, radii = [], [], []
    split_parts = {"root", "lowerback", "upperback", "thorax"}
    skip_parts = {"lfingers", "rfingers", "lthumb", "rthumb", "lhipjoint", "rhipjoint", "ltoes", "rtoes"}
    for column, name in enumerate(PART_NAMES):
        if name in skip_parts:
            continue
        members = np.flatnonzero((body.part_labels == column) & (body.materials == SKIN))
        groups = [members]
        if name in split_parts:
            groups = [members[rest[members, 0] >= 0.0], members[rest[members, 0] < 0.0]]
        for group in groups:
            if len(group) < 20:
                continue
            points = rest[group]
            centre = points.mean(axis=0)
            _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
            axis = vt[0]
            t = (points - centre) @ axis
            radial = np.linalg.norm(points - centre - t[:, None] * axis, axis=1)
            radius = float(np.median(radial))
            lo, hi = np.percentile(t, [5.0, 95.0])
            lo, hi = lo + radius, hi - radius
            if hi < lo:
                lo = hi = 0.5 * (lo + hi)
            ends = np.stack([centre + lo * axis, centre + hi * axis])
            bones.append(joints[column])
            local.append(np.concatenate([ends, np.ones((2, 1))], axis=1))
            radii.append(radius * body.girth_scale)
    return np.asarray(bones, dtype=np.int64), np.asarray(local), np.asarray(radii)
