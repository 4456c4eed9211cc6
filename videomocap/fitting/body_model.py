"""The depth fitter's body: the capsule proxy and the surface sample of a skinned ``Body`` in
per-bone form (so bone lengths and girth stay parameters), and single-pose kinematics with the
world axis and pivot of every dof (for Jacobians). ``fitting.depth`` fits them to depth points.

A capsule end (or surface vertex) is ``start_k + R_k (a L_k d_k + g p)`` for bone ``k`` (start
``start_k``, world rotation ``R_k``, length ``L_k``, rest direction ``d_k``), with ``a`` its
fraction along the bone, ``p`` its rest offset across it and ``g`` the girth scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from videomocap.body import Body
from videomocap.skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class CapsuleBody:
    """The capsule proxy of a ``Body`` in per-bone form (see the module docstring).

    ``bones (C,)`` joint index carrying each capsule; ``along (C, 2)`` end fractions of the bone
    length; ``across (C, 2, 3)`` rest offsets across the bone (metres, at girth 1);
    ``radii (C,)`` metres at girth 1; ``stature`` metres (the body's rest height, sole to crown).
    """

    skeleton: Skeleton
    bones: np.ndarray
    along: np.ndarray
    across: np.ndarray
    radii: np.ndarray
    stature: float

    @classmethod
    def from_body(cls, body: Body) -> CapsuleBody:
        skeleton = body.skeleton
        zero = np.zeros(skeleton.n_dofs)
        ends = body.capsules(zero)  # (C, 2, 3), rest pose: every R_k is the identity
        positions, rotations = _fk_rest(skeleton)
        starts = body.bone_starts(positions, rotations)[body.capsule_bones]  # (C, 3)
        local = ends - starts[:, None, :]
        lengths = skeleton.lengths[body.capsule_bones]
        directions = skeleton.directions[body.capsule_bones]
        dot = np.einsum("cei,ci->ce", local, directions)
        along = np.where(lengths[:, None] > 1e-9, dot / np.maximum(lengths[:, None], 1e-9), 0.0)
        across = local - np.where(lengths[:, None, None] > 1e-9, dot[..., None] * directions[:, None, :], 0.0)
        rest = body.rest_vertices()
        return cls(
            skeleton,
            body.capsule_bones.copy(),
            along,
            across,
            body.capsule_radii.copy(),
            float(rest[:, 1].max() - rest[:, 1].min()),
        )


@dataclass(frozen=True, eq=False)
class SurfaceModel:
    """A subsample of the skinned body's surface, each vertex rigid on its dominant bone, in the
    same per-bone form as ``CapsuleBody`` (so lengths and girth stay parameters): ``bones (V,)``,
    ``along (V,)``, ``across (V, 3)`` metres, ``normals (V, 3)`` rest-frame unit normals."""

    bones: np.ndarray
    along: np.ndarray
    across: np.ndarray
    normals: np.ndarray

    @classmethod
    def from_body(cls, body: Body, count: int = 1500, seed: int = 0) -> SurfaceModel:
        skeleton = body.skeleton
        rest = body.rest_vertices()
        normals = _vertex_normals(rest, body.faces)
        dominant = body.influences[np.arange(len(rest)), np.argmax(body.influence_weights, axis=1)]
        pick = np.random.default_rng(seed).choice(len(rest), min(count, len(rest)), replace=False)
        pick.sort()
        positions, rotations = _fk_rest(skeleton)
        starts = body.bone_starts(positions, rotations)[dominant[pick]]
        local = rest[pick] - starts
        bones = dominant[pick].astype(np.int64)
        lengths = skeleton.lengths[bones]
        directions = skeleton.directions[bones]
        dot = np.einsum("vi,vi->v", local, directions)
        along = np.where(lengths > 1e-9, dot / np.maximum(lengths, 1e-9), 0.0)
        across = local - np.where(lengths[:, None] > 1e-9, dot[:, None] * directions, 0.0)
        return cls(bones, along, across, normals[pick])


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals ``(V, 3)`` of a triangle mesh."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    face = np.cross(b - a, c - a)
    out = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(out, faces[:, k], face)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _fk_rest(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    from videomocap.skeleton import fk

    return fk(skeleton, np.zeros(skeleton.n_dofs))


class Kinematics:
    """Single-pose forward kinematics of a ``Skeleton`` with the world axis of every rotation
    dof, for Jacobians: ``pose(dofs, lengths)`` gives positions ``(J, 3)``, rotations
    ``(J, 3, 3)``, and per dof column its axis ``(D, 3)`` (zero for translations) and pivot
    ``(D, 3)`` (the joint's start). Batched per tree level: a pose costs ~0.3 ms."""

    def __init__(self, skeleton: Skeleton):
        self.skeleton = skeleton
        self.parents = skeleton.parents
        J, D = skeleton.n_joints, skeleton.n_dofs
        self.axes_c = skeleton.axes
        self.directions = skeleton.directions
        # per joint its rotation columns in application order (first applied first), padded to 3
        order = np.full((J, 3), -1)
        axis_of = np.zeros((J, 3), dtype=int)
        translations = []
        for j in range(J):
            chans = [(c, ch) for c, (joint, ch) in enumerate(skeleton.channels) if joint == j]
            rot = [(c, "xyz".index(ch[1])) for c, ch in chans if ch[0] == "r"]
            if j == 0:  # the root composes in the ASF root order whatever the column order
                by_axis = {a: c for c, a in rot}
                rot = [
                    (by_axis[a], a)
                    for a in ("xyz".index(x.lower()) for x in skeleton.root_rotation_order)
                    if a in by_axis
                ]
            for n, (c, a) in enumerate(rot):
                order[j, n] = c
                axis_of[j, n] = a
            translations += [(c, "xyz".index(ch[1])) for c, ch in chans if ch[0] == "t"]
        self.order, self.axis_of = order, axis_of
        self.translations = translations
        self.column_axis = np.zeros(D, dtype=int)
        for j in range(J):
            for n in range(3):
                if order[j, n] >= 0:
                    self.column_axis[order[j, n]] = axis_of[j, n]
        self.rotation_columns = np.array(sorted(c for c in order.ravel() if c >= 0))
        depth = np.zeros(J, dtype=int)
        for j in range(1, J):
            depth[j] = depth[self.parents[j]] + 1
        self.levels = [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]
        ancestors = np.zeros((J, J), dtype=bool)  # ancestors[k, j]: j on the path root..k
        for k in range(J):
            j = k
            while j >= 0:
                ancestors[k, j] = True
                j = self.parents[j]
        self.ancestors = ancestors
        self.joint_of_column = np.array([joint for joint, _ in skeleton.channels])
        self._eye = np.eye(3)

    def pose(self, dofs: np.ndarray, lengths: np.ndarray):
        skeleton = self.skeleton
        J, D = skeleton.n_joints, skeleton.n_dofs
        # elementary rotations of every channel slot (identity where a joint has fewer)
        angles = np.where(self.order >= 0, dofs[np.maximum(self.order, 0)], 0.0)  # (J, 3)
        c, s = np.cos(angles), np.sin(angles)
        E = np.zeros((J, 3, 3, 3))
        a = self.axis_of
        b, k = (a + 1) % 3, (a + 2) % 3
        jj, nn = np.meshgrid(np.arange(J), np.arange(3), indexing="ij")
        E[jj, nn, a, a] = 1.0
        E[jj, nn, b, b] = c
        E[jj, nn, k, k] = c
        E[jj, nn, b, k] = -s
        E[jj, nn, k, b] = s
        # local axes: lambda_n = C (E_2 ... E_{n+1}) e_{a_n}, in the parent's frame
        C = self.axes_c
        tail2 = C
        tail1 = C @ E[:, 2]
        tail0 = tail1 @ E[:, 1]
        M = E[:, 2] @ E[:, 1] @ E[:, 0]
        local = C @ M @ np.swapaxes(C, 1, 2)
        lam = np.stack([tail0[jj[:, 0], :, a[:, 0]], tail1[jj[:, 0], :, a[:, 1]], tail2[jj[:, 0], :, a[:, 2]]], axis=1)
        rotations = np.empty((J, 3, 3))
        positions = np.empty((J, 3))
        rotations[0] = local[0]
        positions[0] = skeleton.root_position
        for column, axis in self.translations:
            positions[0, axis] += dofs[column]
        offsets = lengths[:, None] * self.directions
        for level in self.levels:
            parents = self.parents[level]
            rotations[level] = rotations[parents] @ local[level]
            positions[level] = positions[parents] + np.einsum("jab,jb->ja", rotations[level], offsets[level])
        parent_rot = np.concatenate([self._eye[None], rotations[self.parents[1:]]])
        parent_pos = np.concatenate([positions[:1], positions[self.parents[1:]]])
        axes = np.zeros((D, 3))
        pivots = np.zeros((D, 3))
        valid = self.order >= 0
        cols = self.order[valid]
        jv = jj[valid]
        axes[cols] = np.einsum("nab,nb->na", parent_rot[jv], lam[valid])
        pivots[cols] = parent_pos[jv]
        return positions, rotations, axes, pivots
