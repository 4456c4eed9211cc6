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

from videomocap.rotations import axis_rotation, euler_to_matrix, project_to_axes, sixd_to_matrix
from videomocap.skeleton import Skeleton, root_positions

_AXIS = {"X": 0, "Y": 1, "Z": 2}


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

    @cached_property
    def _groups(self) -> tuple[tuple[str, np.ndarray, np.ndarray, np.ndarray], ...]:
        """Per rotation order: (order, member positions, dof columns (n, k), 6D map (n, 9, 6)).

        The 6D of ``L = C M C^T`` is linear in ``M``: ``sixd = vec(M) @ A`` with
        ``A[a * 3 + b, c * 3 + r] = C[r, a] C[c, b]`` (6D = column 0, then column 1).
        """
        by_order: dict[str, list[int]] = {}
        for n, order in enumerate(self.orders):
            by_order.setdefault(order, []).append(n)
        out = []
        for order, members in by_order.items():
            c = self.skeleton.axes[[self.joints[n] for n in members]]
            linear = np.einsum("nra,ncb->nabcr", c, c[:, :2]).reshape(len(members), 9, 6)
            columns = np.stack([self.columns[n] for n in members])
            out.append((order, np.array(members), columns, linear))
        return tuple(out)

    def _rotation_view(self, array: np.ndarray) -> np.ndarray:
        """``(..., F)`` -> a ``(..., n_joints, 6)`` view of the rotation features."""
        return array[..., : self.n_rotation_features].reshape(array.shape[:-1] + (len(self.joints), 6))

    def features(self, dofs: np.ndarray) -> np.ndarray:
        """``(..., D)`` dofs (radians, metres) to ``(..., F)`` features."""
        return self._evaluate(self._check(dofs), jacobian=False)[0]

    def features_and_jacobian(self, dofs: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Features ``(..., F)`` and Jacobian blocks (d feature / d dof) for ``pullback``.

        One block ``(..., n, 6, k)`` per group of joints sharing a rotation order (``n``
        joints of ``k`` dofs); the root-position features have the constant Jacobian
        ``1 / leg`` on the t channels.
        """
        return self._evaluate(self._check(dofs), jacobian=True)

    def _evaluate(self, dofs: np.ndarray, jacobian: bool) -> tuple[np.ndarray, list[np.ndarray]]:
        batch = dofs.shape[:-1]
        flat = dofs.reshape(-1, dofs.shape[-1])
        B = len(flat)
        out = np.empty((B, self.n_features))
        rotation_out = self._rotation_view(out)
        blocks = []
        for order, members, columns, linear in self._groups:
            n, k = columns.shape
            angles = np.moveaxis(flat[:, columns], 1, 0)  # (n, B, k)
            m = euler_to_matrix(angles, order)  # (n, B, 3, 3)
            if jacobian:
                stack = np.empty((n, B, k + 1, 3, 3))
                stack[:, :, 0] = m
                for i in range(k):
                    stack[:, :, i + 1] = _derivative(m, angles, order, i)
            else:
                stack = m[:, :, None]
            S = k + 1 if jacobian else 1
            sixd = np.matmul(stack.reshape(n, B * S, 9), linear).reshape(n, B, S, 6)
            rotation_out[:, members, :] = np.moveaxis(sixd[:, :, 0], 0, 1)
            if jacobian:
                blocks.append(np.moveaxis(sixd[:, :, 1:], 0, 1).swapaxes(-1, -2))  # (B, n, 6, k)
        out[:, -3:] = self._root_feature(flat)
        out = out.reshape(batch + (self.n_features,))
        return out, [block.reshape(batch + block.shape[1:]) for block in blocks]

    def pullback(self, gradient: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
        """Chain rule: ``(..., F)`` gradient w.r.t. features -> ``(..., D)`` gradient w.r.t. dofs."""
        gradient = np.asarray(gradient, dtype=np.float64)
        out = np.zeros(gradient.shape[:-1] + (self.skeleton.n_dofs,))
        rotation_gradient = self._rotation_view(gradient)
        for (_, members, columns, _), block in zip(self._groups, blocks, strict=True):
            g = rotation_gradient[..., members, :]  # (..., n, 6)
            contribution = np.einsum("...nf,...nfk->...nk", g, block)
            out[..., columns.ravel()] += contribution.reshape(contribution.shape[:-2] + (-1,))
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
        flat = features.reshape(-1, features.shape[-1])
        B = len(flat)
        if reference is None:
            dofs = np.zeros((B, skel.n_dofs))
        else:
            reference = np.broadcast_to(np.asarray(reference, dtype=np.float64), batch + (skel.n_dofs,))
            dofs = reference.reshape(B, skel.n_dofs).copy()
        # All joints at once: 6D -> L, then M = C^T L C, then each order group's Euler angles.
        local = sixd_to_matrix(self._rotation_view(flat))  # (B, n, 3, 3)
        axes = skel.axes[list(self.joints)]
        m = np.swapaxes(axes, -1, -2) @ local @ axes
        for order, members, columns, _ in self._groups:
            angles = project_to_axes(m[:, members], order)  # (B, n, k)
            if reference is not None:
                previous = dofs[:, columns]
                if len(order) == 3 and len(set(order)) == 3:
                    angles = _nearest_branch(angles, previous, order)
                else:
                    angles = _wrap_near(angles, previous)
            dofs[:, columns] = angles
        for axis, c in enumerate(self.translation_columns):
            if c >= 0:
                dofs[:, c] = flat[:, self.n_rotation_features + axis] * self.leg - skel.root_position[axis]
        return dofs.reshape(batch + (skel.n_dofs,))


def _derivative(m: np.ndarray, angles: np.ndarray, order: str, i: int) -> np.ndarray:
    """``dM / d angles[..., i]`` for ``M = R_k ... R_1`` (``(..., 3, 3)``), without products.

    With ``G_a = [e_a]x``: the first axis gives ``M G_a``, the last ``G_a M``, the middle of
    three ``[R_3 e_2]x M`` (the generator carried through the last rotation).
    """
    a = _AXIS[order[i]]
    b, c = (a + 1) % 3, (a + 2) % 3
    out = np.zeros_like(m)
    if i == 0:
        # M [e_a]x: columns (e_a x e_j): b -> M[:, c], c -> -M[:, b].
        out[..., :, b] = m[..., :, c]
        out[..., :, c] = -m[..., :, b]
    elif i == len(order) - 1:
        # [e_a]x M: rows b -> -M[c, :], c -> M[b, :].
        out[..., b, :] = -m[..., c, :]
        out[..., c, :] = m[..., b, :]
    else:
        v = axis_rotation(order[-1], angles[..., -1])[..., :, a]  # R_3 e_a
        # [v]x M, column by column: v x M[:, j].
        out[..., 0, :] = v[..., 1, None] * m[..., 2, :] - v[..., 2, None] * m[..., 1, :]
        out[..., 1, :] = v[..., 2, None] * m[..., 0, :] - v[..., 0, None] * m[..., 2, :]
        out[..., 2, :] = v[..., 0, None] * m[..., 1, :] - v[..., 1, None] * m[..., 0, :]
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
