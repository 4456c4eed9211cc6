"""The prior's representation: dofs <-> wrap-free, bone-length-free features, with Jacobians.

A pose is described by the 6D representation (``rotations.matrix_to_6d``: the first two columns)
of every rotating bone's *local* rotation ``L_k = C_k M_k C_k^T`` (relative to its parent, in
the world-aligned rest frame, so it reads the same whatever a subject's ASF axis angles are),
the root's global rotation the same way, and the root position divided by the leg length (so
a tall and a short performer doing the same motion give the same numbers). Features are
``(..., F)``: ``6 * len(joints)`` rotation features in joint order, then 3 root-position ones.

Each joint's features depend on its own dofs only, so the Jacobian is block-diagonal: it is
returned as one ``(..., 6, k)`` block per joint (``k`` its rotation dofs).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from videomocap.rotations import axis_rotation, matrix_to_6d, sixd_to_matrix
from videomocap.skeleton import Skeleton, dofs_from_local_rotations, root_positions

_AXIS = {"X": 0, "Y": 1, "Z": 2}
# so(3) generators G_i with d/dt R_i(t) = G_i R_i(t).
_GENERATORS = np.zeros((3, 3, 3))
for _i in range(3):
    _j, _k = (_i + 1) % 3, (_i + 2) % 3
    _GENERATORS[_i, _k, _j] = 1.0
    _GENERATORS[_i, _j, _k] = -1.0


def leg_length(skeleton: Skeleton) -> float:
    """Rest height of the root above the lowest joint (metres): the root-position unit."""
    rest = skeleton.rest_positions()
    return max(float(rest[0, 1] - rest[:, 1].min()), 1e-6)


@dataclass(frozen=True, eq=False)
class FeatureMap:
    """The feature map of one skeleton for a list of joint names (the prior's joints).

    ``FeatureMap.for_skeleton(skel, joints)``; ``features(dofs)`` ``(..., D) -> (..., F)``,
    ``jacobian_blocks(dofs)`` and ``to_dofs(features)``. Raises ``KeyError`` when the skeleton
    lacks one of ``joints`` or gives it a different number of rotation dofs than ``dof_counts``.
    """

    skeleton: Skeleton
    joints: tuple[int, ...]  # joint indices in the skeleton, in the prior's order
    orders: tuple[str, ...]  # rotation axes per joint, in the order applied
    columns: tuple[np.ndarray, ...]  # dof columns per joint, matching ``orders``
    translation_columns: np.ndarray  # (3,) root t-channel columns (x, y, z), -1 if absent
    leg: float

    @classmethod
    def for_skeleton(cls, skeleton: Skeleton, joint_names: tuple[str, ...]) -> FeatureMap:
        joints, orders, columns = [], [], []
        for name in joint_names:
            j = skeleton.index(name)
            cols = [c for c, (joint, channel) in enumerate(skeleton.channels) if joint == j and channel[0] == "r"]
            order = "".join(skeleton.channels[c][1][1].upper() for c in cols)
            if j == 0:
                # The root composes its rotation in the ASF root axis order.
                by_axis = dict(zip(order, cols, strict=True))
                order = "".join(a for a in skeleton.root_rotation_order if a in by_axis)
                cols = [by_axis[a] for a in order]
            if not cols:
                raise KeyError(f"bone {name!r} has no rotation dofs in this skeleton")
            joints.append(j)
            orders.append(order)
            columns.append(np.array(cols))
        translation = np.full(3, -1)
        for c, (joint, channel) in enumerate(skeleton.channels):
            if joint == 0 and channel[0] == "t":
                translation["xyz".index(channel[1])] = c
        return cls(skeleton, tuple(joints), tuple(orders), tuple(columns), translation, leg_length(skeleton))

    @property
    def n_rotation_features(self) -> int:
        return 6 * len(self.joints)

    @property
    def n_features(self) -> int:
        return 6 * len(self.joints) + 3

    @cached_property
    def dof_counts(self) -> tuple[int, ...]:
        return tuple(len(c) for c in self.columns)

    def _check(self, dofs: np.ndarray) -> np.ndarray:
        dofs = np.asarray(dofs, dtype=np.float64)
        if dofs.ndim < 1 or dofs.shape[-1] != self.skeleton.n_dofs:
            raise ValueError(f"dofs must have shape (..., {self.skeleton.n_dofs}), got {dofs.shape}")
        return dofs

    def _root_feature(self, dofs: np.ndarray) -> np.ndarray:
        return root_positions(self.skeleton, dofs) / self.leg

    def features(self, dofs: np.ndarray) -> np.ndarray:
        """``(..., D)`` dofs (radians, metres) to ``(..., F)`` features."""
        dofs = self._check(dofs)
        out = np.empty(dofs.shape[:-1] + (self.n_features,))
        axes = self.skeleton.axes
        for n, (j, order, cols) in enumerate(zip(self.joints, self.orders, self.columns, strict=True)):
            m = _euler(dofs[..., cols], order)
            local = axes[j] @ m @ axes[j].T
            out[..., 6 * n : 6 * n + 6] = matrix_to_6d(local)
        out[..., -3:] = self._root_feature(dofs)
        return out

    def features_and_jacobian(self, dofs: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Features ``(..., F)`` and per-joint Jacobian blocks ``(..., 6, k_n)`` (d feature / d dof).

        The root-position features have the constant Jacobian ``1 / leg`` on the t channels.
        """
        dofs = self._check(dofs)
        out = np.empty(dofs.shape[:-1] + (self.n_features,))
        blocks = []
        axes = self.skeleton.axes
        for n, (j, order, cols) in enumerate(zip(self.joints, self.orders, self.columns, strict=True)):
            angles = dofs[..., cols]
            # M = R_n ... R_1; dM/dt_i = M [P_i^T e_i]x with P_i = R_i ... R_1.
            partial = None
            dms = []
            for i, axis in enumerate(order):
                r = axis_rotation(axis, angles[..., i])
                partial = r if partial is None else r @ partial
                dms.append((partial, _AXIS[axis]))
            m = partial
            c = axes[j]
            local = c @ m @ c.T
            out[..., 6 * n : 6 * n + 6] = matrix_to_6d(local)
            block = np.empty(dofs.shape[:-1] + (6, len(order)))
            for i, (p, a) in enumerate(dms):
                # M P^T G_a P: the generator expressed after the rotations applied so far.
                dm = m @ np.swapaxes(p, -1, -2) @ _GENERATORS[a] @ p
                block[..., i] = matrix_to_6d(c @ dm @ c.T)
            blocks.append(block)
        out[..., -3:] = self._root_feature(dofs)
        return out, blocks

    def pullback(self, gradient: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
        """Chain rule: ``(..., F)`` gradient w.r.t. features -> ``(..., D)`` gradient w.r.t. dofs."""
        out = np.zeros(gradient.shape[:-1] + (self.skeleton.n_dofs,))
        for n, (cols, block) in enumerate(zip(self.columns, blocks, strict=True)):
            out[..., cols] += np.einsum("...f,...fk->...k", gradient[..., 6 * n : 6 * n + 6], block)
        for axis, c in enumerate(self.translation_columns):
            if c >= 0:
                out[..., c] += gradient[..., self.n_rotation_features + axis] / self.leg
        return out

    def to_dofs(self, features: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
        """The dofs closest to ``features`` ``(..., F)`` (each 6D made a rotation first).

        Joints without rotation dofs, or not among the prior's joints, take ``reference``
        ``(..., D)`` (zeros if None). For three-dof joints the Euler solution nearest
        ``reference`` (modulo 2 pi) is chosen, so angles stay on the input's branch.
        """
        features = np.asarray(features, dtype=np.float64)
        batch = features.shape[:-1]
        skel = self.skeleton
        local = np.broadcast_to(np.eye(3), batch + (skel.n_joints, 3, 3)).copy()
        for n, j in enumerate(self.joints):
            local[..., j, :, :] = sixd_to_matrix(features[..., 6 * n : 6 * n + 6])
        if reference is not None:
            reference = np.asarray(reference, dtype=np.float64)
            # Keep the reference's local rotations for joints outside the prior.
            others = [j for j in skel.rotating_joints if j not in self.joints]
            if others:
                from videomocap.skeleton import local_rotations

                local[..., others, :, :] = local_rotations(skel, reference)[..., others, :, :]
        root = features[..., -3:] * self.leg
        dofs = dofs_from_local_rotations(skel, local, root)
        if reference is not None:
            for cols, order in zip(self.columns, self.orders, strict=True):
                if len(order) == 3 and len(set(order)) == 3:
                    dofs[..., cols] = _nearest_branch(dofs[..., cols], reference[..., cols], order)
                else:
                    dofs[..., cols] = _wrap_near(dofs[..., cols], reference[..., cols])
            fixed = np.ones(skel.n_dofs, dtype=bool)
            for cols in self.columns:
                fixed[cols] = False
            fixed[self.translation_columns[self.translation_columns >= 0]] = False
            dofs[..., fixed] = reference[..., fixed]
        return dofs


def _euler(angles: np.ndarray, order: str) -> np.ndarray:
    out = None
    for i, axis in enumerate(order):
        r = axis_rotation(axis, angles[..., i])
        out = r if out is None else r @ out
    return out


def _wrap_near(angles: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``angles`` shifted by multiples of 2 pi to lie nearest ``reference`` (where finite)."""
    ref = np.where(np.isfinite(reference), reference, angles)
    return angles + 2 * np.pi * np.round((ref - angles) / (2 * np.pi))


def _nearest_branch(angles: np.ndarray, reference: np.ndarray, order: str) -> np.ndarray:
    """Of the two Tait-Bryan solutions ``(a, b, c)`` and ``(a + pi, pi - b, c + pi)``, the nearer."""
    other = angles + np.array([np.pi, 0.0, np.pi])
    other[..., 1] = np.pi - angles[..., 1]
    first, second = _wrap_near(angles, reference), _wrap_near(other, reference)
    ref = np.where(np.isfinite(reference), reference, first)
    pick = np.sum((second - ref) ** 2, axis=-1) < np.sum((first - ref) ** 2, axis=-1)
    return np.where(pick[..., None], second, first)
