"""Landmark kinematics with an analytic Jacobian: the body's keypoints as a function of the dofs.

Every landmark of ``body.Body`` is a fixed point of one bone's frame (two for ``pelvis``, the
midpoint of the hip centres), so ``landmark_k = sum_a w_a (start_{j_a} + R_{j_a} local_a)``
with ``start_j`` the parent's end point; that equals ``Body.landmarks`` exactly and costs a
fraction of it. The derivative of a point held by bone ``j`` with respect to a rotation dof of
an ancestor joint ``a`` (or ``a = j``) is ``omega x (p - pivot_a)`` (a revolute joint):
``omega`` is the world axis of that Euler channel and ``pivot_a`` the start of bone ``a``.
For ``dof rx ry rz`` (``M = Rz Ry Rx``, X applied first) the channel ``rx`` turns about
``R_parent C Rz Ry e_x``, ``ry`` about ``R_parent C Rz e_y`` and ``rz`` about ``R_parent C e_z``.
"""

from __future__ import annotations

import numpy as np

from videomocap.body import Body
from videomocap.rotations import cross
from videomocap.skeleton import Skeleton

_AXIS = {"x": 0, "y": 1, "z": 2}


class LandmarkKinematics:
    """``LandmarkKinematics(body, extra)``; ``evaluate(dofs)`` gives landmarks ``(K + E, 3)``
    metres (world frame) and, with ``jacobian=True``, their derivative ``(K + E, 3, D)`` w.r.t.
    the dofs. ``extra``: ``E`` more points, each ``(bone, point in the bone's rest frame relative
    to its start)``; e.g. ``(0, (0, 0.3, 0))`` is 30 cm up the root's own axis."""

    def __init__(self, body: Body, extra: tuple[tuple[int, tuple[float, float, float]], ...] = ()):
        skeleton = body.skeleton
        self.skeleton = skeleton
        weights = body.landmark_weights  # (K, J, 4) homogeneous bind-space point per bone
        rows = []
        for k in range(weights.shape[0]):
            for j in np.flatnonzero(np.abs(weights[k, :, 3]) > 1e-12):
                w = float(weights[k, j, 3])
                bind_point = weights[k, j, :3] / w
                # bone-frame point: R_j (bind_linear p + bind_t) + start_j
                local = body.bind[j, :, :3] @ bind_point + body.bind[j, :, 3]
                rows.append((k, int(j), w, local))
        # extra points (rows after the K landmarks): (bone, point in the bone's frame, metres)
        for n, (j, local) in enumerate(extra):
            rows.append((weights.shape[0] + n, int(j), 1.0, np.asarray(local, dtype=np.float64)))
        self.n_keypoints = weights.shape[0] + len(extra)
        self.keypoint = np.array([r[0] for r in rows])
        self.bone = np.array([r[1] for r in rows])
        self.weight = np.array([r[2] for r in rows])
        self.local = np.array([r[3] for r in rows])
        self.bone_parent = np.maximum(skeleton.parents[self.bone], 0)
        self._plan = _rotation_plan(skeleton)
        J = skeleton.n_joints
        ancestor = np.zeros((J, J), dtype=bool)  # ancestor[a, j]: a is j or above it
        for j in range(J):
            a = j
            while a >= 0:
                ancestor[a, j] = True
                a = skeleton.parents[a]
        # only the joints that carry a landmark or sit above one (not hands, fingers, toes' tips)
        needed = ancestor[:, self.bone].any(axis=1)
        self._plan = [entry for entry in self._plan if needed[entry[0]]]
        self._rotation_columns = np.array([c for _, cols, _ in self._plan for c in cols], dtype=np.int64)
        self._rotation_joints = np.array([j for j, cols, _ in self._plan for _ in cols], dtype=np.int64)
        self._rotation_letters = "".join(order for _, _, order in self._plan)
        self._mask = ancestor[self._rotation_joints][:, self.bone] * self.weight  # (Dr, A)
        self._translation = [(c, "xyz".index(ch[1])) for c, (j, ch) in enumerate(skeleton.channels)
                             if j == 0 and ch[0] == "t"]
        scatter = np.zeros((self.n_keypoints, len(rows)))
        scatter[self.keypoint, np.arange(len(rows))] = 1.0
        self._scatter = scatter
        # ``evaluate``'s plan, vectorised over the planned joints P: per joint its local rotation
        # is C E_1 .. E_m C^T (C its ASF axis matrix, E its channels' elementary rotations, last
        # applied first); each channel's axis is the parent's frame times a column of a partial
        # product of that chain (slot k: C E_1 .. E_k, before the (k+1)-th factor)
        plan_joints = [j for j, _, _ in self._plan]
        self._plan_axes = np.stack([skeleton.axes[j] for j in plan_joints]).astype(np.float64)  # (P, 3, 3)
        slots = np.full((len(plan_joints), 3), -1, dtype=np.int64)  # elementary index per slot
        channel_slot, channel_axis, channel_joint = [], [], []
        n = 0
        for p, (j, columns, order) in enumerate(self._plan):
            if len(columns) > 3:
                raise ValueError(f"joint {skeleton.names[j]}: more than 3 rotation channels")
            for i in range(len(columns)):
                k = len(columns) - 1 - i  # slot k: channel i, last applied first
                slots[p, k] = n + i
                channel_slot.append((p, k))
                channel_axis.append(_AXIS[order[i]])
                channel_joint.append(j)
            n += len(columns)
        self._slots = slots
        # per elementary rotation (the order of ``_rotation_columns``): its joint's plan row, slot, axis
        self._channel_row = np.array([r for r, _ in channel_slot], dtype=np.int64)
        self._channel_k = np.array([k for _, k in channel_slot], dtype=np.int64)
        self._channel_axis = np.array(channel_axis, dtype=np.int64)
        channel_parent = np.array([skeleton.parents[j] for j in channel_joint], dtype=np.int64)
        self._channel_from_parent = (channel_parent >= 0)[:, None, None]
        self._channel_parent = np.maximum(channel_parent, 0)
        self._chain = [(int(j), int(skeleton.parents[j]), p) for p, j in enumerate(plan_joints)]
        parents = skeleton.parents
        self._starts_from_parent = (parents[self.bone] >= 0)[:, None]
        self._pivot_from_parent = (parents[self._rotation_joints] >= 0)[:, None]
        self._pivot_joint = np.maximum(parents[self._rotation_joints], 0)
        self._mask3 = np.ascontiguousarray(self._mask[..., None])
        self._weight_column = self.weight[:, None]
        self._total = self._scatter @ self.weight

    def evaluate(self, dofs: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Landmarks ``(K, 3)`` and (if asked) Jacobian ``(K, 3, D)`` for dofs ``(D,)``."""
        skeleton = self.skeleton
        dofs = np.asarray(dofs, dtype=np.float64)
        J = skeleton.n_joints
        elementary = _elementary(self._rotation_letters, dofs[self._rotation_columns])
        padded = np.concatenate([elementary, np.eye(3)[None]])  # index -1: no channel in that slot
        partial = np.empty((4,) + self._plan_axes.shape)  # (slot, P, 3, 3): C E_1 .. E_slot
        partial[0] = self._plan_axes
        for k in range(3):
            partial[k + 1] = partial[k] @ padded[self._slots[:, k]]
        local = partial[3] @ self._plan_axes.transpose(0, 2, 1)  # (P, 3, 3)
        rotations = np.empty((J, 3, 3))
        positions = np.empty((J, 3))
        for j, parent, p in self._chain:
            if parent < 0:
                rotations[j] = local[p]
                positions[j] = skeleton.root_position
                for column, axis in self._translation:
                    positions[j, axis] += dofs[column]
            else:
                rotations[j] = rotations[parent] @ local[p]
                positions[j] = positions[parent] + rotations[j] @ skeleton.offsets[j]
        starts = np.where(self._starts_from_parent, positions[self.bone_parent], positions[0])
        points = starts + (rotations[self.bone] @ self.local[:, :, None])[:, :, 0]  # (A, 3)
        landmarks = self._scatter @ (points * self._weight_column)
        if not jacobian:
            return landmarks, None
        columns = partial[self._channel_k, self._channel_row, :, self._channel_axis]  # (Dr, 3)
        frames = np.where(self._channel_from_parent, rotations[self._channel_parent], np.eye(3))
        axes = (frames @ columns[:, :, None])[:, :, 0]  # omega per rotation channel (world)
        pivots = np.where(self._pivot_from_parent, positions[self._pivot_joint], positions[0])
        lever = points[None, :, :] - pivots[:, None, :]  # (Dr, A, 3)
        moved = cross(axes[:, None, :], lever) * self._mask3  # (Dr, A, 3)
        jac = np.zeros((self.n_keypoints, 3, skeleton.n_dofs))
        Dr = len(self._rotation_columns)
        per_key = (self._scatter @ moved.transpose(1, 0, 2).reshape(len(self.bone), Dr * 3)).reshape(-1, Dr, 3)
        jac[:, :, self._rotation_columns] = per_key.transpose(0, 2, 1)
        for column, axis in self._translation:
            jac[:, axis, column] = self._total
        return landmarks, jac


def _rotation_plan(skeleton: Skeleton) -> list[tuple[int, list[int], str]]:
    """Per joint in topological order: (joint, rotation dof columns in the order applied,
    channel letters). The root's are in the ASF root axis order, as ``skeleton.fk`` does."""
    plan = []
    for j in range(skeleton.n_joints):
        columns, order = [], ""
        for column, (joint, channel) in enumerate(skeleton.channels):
            if joint == j and channel[0] == "r":
                columns.append(column)
                order += channel[1]
        if j == 0 and columns:
            by_axis = dict(zip(order, columns, strict=True))
            order = "".join(a for a in skeleton.root_rotation_order.lower() if a in by_axis)
            columns = [by_axis[a] for a in order]
        plan.append((j, columns, order))
    return plan


def _elementary(letters: str, angles: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)`` rotations about the axes ``letters[i]`` by ``angles[i]`` radians."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((len(letters), 3, 3))
    for letter, (a, b) in (("x", (1, 2)), ("y", (2, 0)), ("z", (0, 1))):
        rows = np.array([i for i, x in enumerate(letters) if x == letter], dtype=np.int64)
        if len(rows) == 0:
            continue
        axis = "xyz".index(letter)
        out[rows, axis, axis] = 1.0
        out[rows, a, a] = c[rows]
        out[rows, b, b] = c[rows]
        out[rows, a, b] = -s[rows]
        out[rows, b, a] = s[rows]
    return out
