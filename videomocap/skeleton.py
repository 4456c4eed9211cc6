"""Skeleton and Motion: the ASF skeleton flattened for numpy, batched kinematics, retargeting.

A ``Skeleton`` is the ASF in SI units and topological order; a ``Motion`` is ``(T, D)`` dofs on
one skeleton (angles in radians, translations in metres) at ``fps``. Kinematics follow the CMU
viewer convention (DESIGN.md): ``L_k = C_k M_k C_k^-1``, ``R_k = R_parent L_k``, bone end
``p_k = p_parent + R_k (length_k direction_k)``. Everything is vectorised over frames; the only
Python loop is over the ~31 bones.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from videomocap import acclaim
from videomocap.errors import FormatError
from videomocap.rotations import euler_to_matrix, project_to_axes

# CMU's AMC line order (root, spine and head, right arm, left arm, right leg, left leg).
CMU_AMC_ORDER = (
    "root lowerback upperback thorax lowerneck upperneck head rclavicle rhumerus rradius rwrist "
    "rhand rfingers rthumb lclavicle lhumerus lradius lwrist lhand lfingers lthumb rfemur rtibia "
    "rfoot rtoes lfemur ltibia lfoot ltoes"
).split()

CMU_FPS = 120.0
_CMU_60FPS_SUBJECTS = {"60", "61"}


@dataclass(frozen=True, eq=False)
class Skeleton:
    """An ASF skeleton in metres and radians, bones in topological order (``names[0] == "root"``).

    Arrays (``J`` joints = bones + root, ``D`` dofs):

    - ``parents`` ``(J,)`` int, -1 for the root;
    - ``directions`` ``(J, 3)`` rest directions as the ASF gives them (unit to ~1e-7), world frame;
      ``lengths`` ``(J,)`` metres;
    - ``axis_angles`` ``(J, 3)`` radians with ``axis_orders[j]`` (the ASF ``axis``), giving
      ``axes`` ``(J, 3, 3)`` = ``C_k``;
    - ``channels``: one ``(joint, channel)`` per dof column, channel in ``tx ty tz rx ry rz l``;
      the root's first, in the ASF ``:root order``;
    - ``limits`` ``(D, 2)``: radians for rotations, metres for translations, ``inf`` if none.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    directions: np.ndarray
    lengths: np.ndarray
    axis_angles: np.ndarray
    axis_orders: tuple[str, ...]
    channels: tuple[tuple[int, str], ...]
    limits: np.ndarray
    root_rotation_order: str = "XYZ"
    root_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    unit_m: float = acclaim.INCH_M / 0.45
    name: str = "VICON"
    bone_ids: tuple[int | None, ...] = ()
    documentation: tuple[str, ...] = ()

    # ------------------------------------------------------------------ structure
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_dofs(self) -> int:
        return len(self.channels)

    def index(self, name: str) -> int:
        """The joint index of bone ``name`` (``"root"`` is 0). Raises ``KeyError``."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no bone {name!r} in skeleton ({' '.join(self.names)})") from None

    @cached_property
    def _index(self) -> dict[str, int]:
        return {name: j for j, name in enumerate(self.names)}

    @cached_property
    def axes(self) -> np.ndarray:
        """``(J, 3, 3)`` axis matrices ``C_k`` from ``axis_angles`` in each bone's ``axis_orders``."""
        return np.stack([euler_to_matrix(self.axis_angles[j], order) for j, order in enumerate(self.axis_orders)])

    @cached_property
    def dof_slices(self) -> tuple[slice, ...]:
        """Per joint, the slice of its dof columns (empty for bones without dofs)."""
        out = []
        for j in range(self.n_joints):
            columns = [c for c, (joint, _) in enumerate(self.channels) if joint == j]
            out.append(slice(columns[0], columns[-1] + 1) if columns else slice(0, 0))
        return tuple(out)

    def joint_channels(self, j: int) -> tuple[str, ...]:
        """The channel names of joint ``j`` in dof order, e.g. ``("rx", "ry", "rz")``."""
        return tuple(channel for joint, channel in self.channels if joint == j)

    @cached_property
    def dof_names(self) -> tuple[str, ...]:
        """``"bone.channel"`` per dof column, e.g. ``"lfemur.rx"``."""
        return tuple(f"{self.names[j]}.{c}" for j, c in self.channels)

    @cached_property
    def rotating_joints(self) -> tuple[int, ...]:
        """Joints with at least one rotation dof (the root included)."""
        return tuple(j for j in range(self.n_joints) if any(c[0] == "r" for c in self.joint_channels(j)))

    @cached_property
    def _plan(self) -> tuple:
        """Per joint: (rotation order, rotation columns, translation columns+axes, l column)."""
        plan = []
        for j in range(self.n_joints):
            rotation_order, rotation_columns, translation, length_column = "", [], [], None
            for column, (joint, channel) in enumerate(self.channels):
                if joint != j:
                    continue
                if channel[0] == "r":
                    rotation_order += channel[1].upper()
                    rotation_columns.append(column)
                elif channel == "l":
                    length_column = column
                else:
                    translation.append((column, "xyz".index(channel[1])))
            if j == 0 and rotation_order:
                # The root's rotation is composed in the ASF root axis order, whatever the
                # order of its columns in the AMC line.
                by_axis = {axis: col for axis, col in zip(rotation_order, rotation_columns, strict=True)}
                rotation_order = "".join(a for a in self.root_rotation_order if a in by_axis)
                rotation_columns = [by_axis[a] for a in rotation_order]
            plan.append((rotation_order, rotation_columns, translation, length_column))
        return tuple(plan)

    @cached_property
    def _conjugators(self) -> np.ndarray:
        """``(J, 9, 9)``: ``vec(M) @ K_k = vec(C_k M C_k^T)`` for row-major 3x3 ``vec``."""
        axes = self.axes
        return np.einsum("nij,nkl->nikjl", axes, axes).reshape(-1, 9, 9).transpose(0, 2, 1).copy()

    @cached_property
    def _levels(self) -> tuple[np.ndarray, ...]:
        """Joint indices by depth in the tree (root excluded), shallowest first."""
        depth = np.zeros(self.n_joints, dtype=np.int64)
        for j in range(1, self.n_joints):
            depth[j] = depth[self.parents[j]] + 1
        return tuple(np.flatnonzero(depth == d) for d in range(1, int(depth.max()) + 1))

    @cached_property
    def _rotation_groups(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Rotation order -> (joints ``(n,)``, dof columns ``(n, len(order))``)."""
        groups: dict[str, tuple[list[int], list[list[int]]]] = {}
        for j, (order, columns, _, _) in enumerate(self._plan):
            if order:
                joints, cols = groups.setdefault(order, ([], []))
                joints.append(j)
                cols.append(columns)
        return {order: (np.array(js), np.array(cs)) for order, (js, cs) in groups.items()}

    # ------------------------------------------------------------------ derived geometry
    @cached_property
    def offsets(self) -> np.ndarray:
        """``(J, 3)`` rest bone vectors ``length * direction`` in metres (root: zeros)."""
        return self.lengths[:, None] * self.directions

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)`` joint positions at zero dofs, metres, root at ``root_position``."""
        return forward_kinematics(self, np.zeros((1, self.n_dofs)))[0]

    def height(self) -> float:
        """Rest-pose height in metres: highest minus lowest joint (CMU: toe tip to head end)."""
        rest = self.rest_positions()
        return float(rest[:, 1].max() - rest[:, 1].min())

    def children(self, j: int) -> tuple[int, ...]:
        return tuple(int(k) for k in np.flatnonzero(self.parents == j))

    # ------------------------------------------------------------------ edits
    def with_lengths(self, lengths: Mapping[str, float] | np.ndarray) -> Skeleton:
        """A copy with new bone lengths (metres): a ``{name: length}`` mapping or a ``(J,)`` array."""
        new = self.lengths.copy()
        if isinstance(lengths, Mapping):
            for name, value in lengths.items():
                new[self.index(name)] = float(value)
        else:
            array = np.asarray(lengths, dtype=np.float64)
            if array.shape != (self.n_joints,):
                raise ValueError(f"lengths must have shape ({self.n_joints},), got {array.shape}")
            new = array.copy()
        if np.any(new < 0) or not np.all(np.isfinite(new)):
            raise ValueError("bone lengths must be finite and non-negative")
        new[0] = 0.0
        return replace(self, lengths=new)

    def scaled(self, factor: float) -> Skeleton:
        """A copy with every bone length (and the root position) times ``factor``."""
        return replace(self, lengths=self.lengths * factor, root_position=self.root_position * factor)

    # ------------------------------------------------------------------ ASF
    @classmethod
    def from_asf(cls, asf: acclaim.Asf) -> Skeleton:
        """Flatten an ``acclaim.Asf`` (file units) into a ``Skeleton`` (metres, radians)."""
        unit = asf.length_unit_m
        angle = np.pi / 180.0 if asf.degrees else 1.0
        by_name = {bone.name: bone for bone in asf.bones}
        parent_of = {child: parent for parent, children in asf.hierarchy for child in children}
        # ASF order when it is topological (CMU's is), else breadth-first from the root.
        order = [bone.name for bone in asf.bones]
        position = {"root": -1}
        topological = True
        for n, name in enumerate(order):
            if parent_of[name] not in position:
                topological = False
                break
            position[name] = n
        if not topological:
            order, frontier = [], ["root"]
            children_of = {parent: list(children) for parent, children in asf.hierarchy}
            while frontier:
                nxt = []
                for parent in frontier:
                    for child in children_of.get(parent, []):
                        order.append(child)
                        nxt.append(child)
                frontier = nxt
        names = ("root", *order)
        index = {name: j for j, name in enumerate(names)}
        J = len(names)
        parents = np.array([-1] + [index[parent_of[name]] for name in order], dtype=np.int64)
        directions = np.zeros((J, 3))
        lengths = np.zeros(J)
        axis_angles = np.zeros((J, 3))
        axis_orders = [asf.root.axis]
        axis_angles[0] = np.asarray(asf.root.orientation) * angle
        channels: list[tuple[int, str]] = [(0, c.lower()) for c in asf.root.order]
        limits: list[tuple[float, float]] = [(-np.inf, np.inf)] * len(asf.root.order)
        for j, name in enumerate(order, start=1):
            bone = by_name[name]
            direction = np.asarray(bone.direction, dtype=np.float64)
            if not np.any(direction) and bone.length > 0:
                raise FormatError(None, None, f"bone {name!r} has a zero direction")
            # Used as the file gives it (unit to the file's precision, ~1e-7), as the spec's
            # end = parent + R (length direction) and CMU-convention readers do.
            directions[j] = direction
            lengths[j] = bone.length * unit
            axis_angles[j] = np.asarray(bone.axis) * angle
            axis_orders.append(bone.axis_order)
            for n, dof in enumerate(bone.dof):
                channels.append((j, dof))
                if bone.limits:
                    low, high = bone.limits[n]
                    scale = angle if dof[0] == "r" else unit
                    limits.append((low * scale, high * scale))
                else:
                    limits.append((-np.inf, np.inf))
        return cls(
            names=names,
            parents=parents,
            directions=directions,
            lengths=lengths,
            axis_angles=axis_angles,
            axis_orders=tuple(axis_orders),
            channels=tuple(channels),
            limits=np.asarray(limits, dtype=np.float64).reshape(-1, 2),
            root_rotation_order=asf.root.axis,
            root_position=np.asarray(asf.root.position, dtype=np.float64) * unit,
            unit_m=unit,
            name=asf.name,
            bone_ids=tuple(by_name[name].id for name in order),
            documentation=asf.documentation,
        )

    def to_asf(self) -> acclaim.Asf:
        """The ``acclaim.Asf`` of this skeleton in CMU units (``length 0.45``, degrees)."""
        unit = self.unit_m
        length_units = acclaim.INCH_M / unit
        degrees = 180.0 / np.pi
        bones = []
        for j in range(1, self.n_joints):
            s = self.dof_slices[j]
            dof = self.joint_channels(j)
            limits = []
            for column, channel in zip(range(s.start, s.stop), dof, strict=True):
                scale = degrees if channel[0] == "r" else 1.0 / unit
                low, high = self.limits[column] * scale
                limits.append((round(float(low), 9), round(float(high), 9)))
            has_limits = bool(dof) and not np.all(np.isinf(self.limits[s]))
            bones.append(
                acclaim.AsfBone(
                    name=self.names[j],
                    direction=tuple(float(v) for v in self.directions[j]),
                    length=float(self.lengths[j] / unit),
                    axis=tuple(float(round(v * degrees, 9)) for v in self.axis_angles[j]),
                    axis_order=self.axis_orders[j],
                    dof=dof,
                    limits=tuple(limits) if has_limits else (),
                    id=(self.bone_ids[j - 1] if len(self.bone_ids) == self.n_joints - 1 else j),
                )
            )
        hierarchy = []
        for j in range(self.n_joints):
            children = self.children(j)
            if children:
                hierarchy.append((self.names[j], tuple(self.names[k] for k in children)))
        root_order = tuple(channel.upper() for joint, channel in self.channels if joint == 0)
        return acclaim.Asf(
            bones=tuple(bones),
            hierarchy=tuple(hierarchy),
            root=acclaim.AsfRoot(
                order=root_order,
                axis=self.root_rotation_order,
                position=tuple(float(v / unit) for v in self.root_position),
                orientation=tuple(float(round(v * degrees, 9)) for v in self.axis_angles[0]),
            ),
            name=self.name,
            units=(("mass", "1.0"), ("length", repr(round(length_units, 12))), ("angle", "deg")),
            documentation=self.documentation,
            comments=("# ASF written by videomocap",),
        )


@dataclass(frozen=True, eq=False)
class Motion:
    """``dofs`` ``(T, D)`` on ``skeleton`` (radians, metres) sampled at ``fps`` frames/s."""

    skeleton: Skeleton
    dofs: np.ndarray
    fps: float = CMU_FPS

    def __post_init__(self) -> None:
        dofs = np.asarray(self.dofs, dtype=np.float64)
        if dofs.ndim != 2 or dofs.shape[1] != self.skeleton.n_dofs:
            raise ValueError(f"dofs must have shape (T, {self.skeleton.n_dofs}), got {dofs.shape}")
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        object.__setattr__(self, "dofs", dofs)

    @property
    def n_frames(self) -> int:
        return int(self.dofs.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to one frame past the last: ``T / fps``."""
        return self.n_frames / self.fps

    def positions(self) -> np.ndarray:
        """``(T, J, 3)`` joint positions, metres, world frame."""
        return forward_kinematics(self.skeleton, self.dofs)

    def __getitem__(self, frames: slice) -> Motion:
        return replace(self, dofs=self.dofs[frames])

    def with_dofs(self, dofs: np.ndarray) -> Motion:
        return replace(self, dofs=np.asarray(dofs, dtype=np.float64))

    def grounded(self) -> Motion:
        """Shifted vertically so the lowest joint over the clip touches ``y = 0``."""
        if self.n_frames == 0:
            return self
        lowest = float(self.positions()[..., 1].min())
        return self.translated((0.0, -lowest, 0.0))

    def translated(self, offset: Sequence[float]) -> Motion:
        """The root translation plus ``offset`` (metres, world frame); needs tx/ty/tz channels."""
        dofs = self.dofs.copy()
        for axis, value in zip("xyz", offset, strict=True):
            if value:
                column = self.skeleton.channels.index((0, f"t{axis}"))
                dofs[:, column] += value
        return self.with_dofs(dofs)

    # ------------------------------------------------------------------ AMC
    @classmethod
    def from_amc(
        cls, skeleton: Skeleton, amc: acclaim.Amc, fps: float = CMU_FPS, path: str | Path | None = None
    ) -> Motion:
        """Motion from an ``acclaim.Amc`` (file units) on ``skeleton``; checks every bone line."""
        T = amc.n_frames
        dofs = np.zeros((T, skeleton.n_dofs))
        angle = np.pi / 180.0 if amc.degrees else 1.0
        for bone in amc.bones:
            if bone not in skeleton._index:
                raise FormatError(path, None, f"AMC bone {bone!r} is not in the skeleton")
        for j, name in enumerate(skeleton.names):
            s = skeleton.dof_slices[j]
            channels = skeleton.joint_channels(j)
            if not channels:
                if name in amc.values and amc.values[name].shape[1]:
                    raise FormatError(path, None, f"AMC gives values for {name}, which has no dofs")
                continue
            if name not in amc.values:
                if amc.fully_specified:
                    raise FormatError(path, None, f"AMC is :FULLY-SPECIFIED but has no line for {name}")
                continue
            values = amc.values[name]
            if values.shape[1] != len(channels):
                raise FormatError(
                    path,
                    None,
                    f"{name}: ASF has {len(channels)} dofs ({' '.join(channels)}), AMC gives {values.shape[1]}",
                )
            scale = np.array([angle if c[0] == "r" else skeleton.unit_m for c in channels])
            dofs[:, s] = values * scale
        return cls(skeleton, dofs, fps)

    def to_amc(self) -> acclaim.Amc:
        """The ``acclaim.Amc`` in file units (degrees; lengths in the skeleton's file unit)."""
        skeleton = self.skeleton
        values: dict[str, np.ndarray] = {}
        for name in amc_bone_order(skeleton):
            j = skeleton.index(name)
            channels = skeleton.joint_channels(j)
            scale = np.array([180.0 / np.pi if c[0] == "r" else 1.0 / skeleton.unit_m for c in channels])
            values[name] = self.dofs[:, skeleton.dof_slices[j]] * scale
        return acclaim.Amc(
            bones=tuple(values),
            frames=np.arange(1, self.n_frames + 1),
            values=values,
            comments=("#!OML:ASF written by videomocap",)
            + ((rate_comment(self.fps),) if np.isfinite(self.fps) and self.fps > 0 else ()),
        )


def amc_bone_order(skeleton: Skeleton) -> tuple[str, ...]:
    """The bones that have dofs, in CMU's AMC line order where names are CMU's, else skeleton order."""
    with_dofs = [name for j, name in enumerate(skeleton.names) if skeleton.joint_channels(j)]
    rank = {name: n for n, name in enumerate(CMU_AMC_ORDER)}
    return tuple(sorted(with_dofs, key=lambda name: (rank.get(name, len(rank)), skeleton.index(name))))


# ---------------------------------------------------------------------- kinematics


def _check_dofs(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    dofs = np.asarray(dofs, dtype=np.float64)
    if dofs.ndim < 1 or dofs.shape[-1] != skeleton.n_dofs:
        raise ValueError(f"dofs must have shape (..., {skeleton.n_dofs}), got {dofs.shape}")
    return dofs


def _joint_major_dof_rotations(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """``M_k`` as ``(J, B, 3, 3)`` for ``(B, D)`` dofs: joint-major, so each joint is contiguous."""
    out = np.empty((skeleton.n_joints, dofs.shape[0], 3, 3))
    out[:] = np.eye(3)
    # Bones sharing a rotation order are converted in one call (vectorised over bones too).
    for order, (joints, columns) in skeleton._rotation_groups.items():
        out[joints] = euler_to_matrix(np.moveaxis(dofs[:, columns], 0, 1), order)
    return out


def _joint_major_local(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """``L_k = C_k M_k C_k^T`` as ``(J, B, 3, 3)``: one 9x9 linear map per joint on the flattened
    ``M_k`` (``vec(C M C^T) = (C kron C) vec(M)``), a single batched GEMM, ~6x faster than two
    broadcast 3x3 products."""
    M = _joint_major_dof_rotations(skeleton, dofs)
    J, B = M.shape[:2]
    return np.matmul(M.reshape(J, B, 9), skeleton._conjugators).reshape(J, B, 3, 3)


def _batch_last(array: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """``(J, B, ...)`` joint-major back to ``(*batch, J, ...)``."""
    moved = np.moveaxis(array, 0, 1)
    return np.ascontiguousarray(moved).reshape(batch + array.shape[:1] + array.shape[2:])


def dof_rotations(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """Each joint's rotation in its own axis frame, ``M_k``, from its Euler dofs.

    ``dof_rotations(skel, dofs)`` with ``dofs`` ``(..., D)`` returns ``(..., J, 3, 3)``; identity for
    joints without rotation dofs. ``dof rx ry rz`` gives ``M = Rz Ry Rx``.
    """
    dofs = _check_dofs(skeleton, dofs)
    flat = dofs.reshape(-1, skeleton.n_dofs)
    return _batch_last(_joint_major_dof_rotations(skeleton, flat), dofs.shape[:-1])


def local_rotations(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """``L_k = C_k M_k C_k^T``, each joint's rotation relative to its parent, ``(..., J, 3, 3)``."""
    dofs = _check_dofs(skeleton, dofs)
    flat = dofs.reshape(-1, skeleton.n_dofs)
    return _batch_last(_joint_major_local(skeleton, flat), dofs.shape[:-1])


def _walk(skeleton: Skeleton, dofs: np.ndarray, want_positions: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The kinematic walk, joint-major inside, batch-first outside.

    Joints are processed a tree level at a time (about 10 levels for CMU's 31 joints), each
    level one batched product over its joints and frames, so a single frame costs little more
    Python than a thousand.
    """
    dofs = _check_dofs(skeleton, dofs)
    batch = dofs.shape[:-1]
    flat = dofs.reshape(-1, skeleton.n_dofs)
    rotations = _joint_major_local(skeleton, flat)  # becomes global in place, level by level
    positions = None
    if want_positions:
        positions = np.empty((skeleton.n_joints, flat.shape[0], 3))
        positions[0] = root_positions(skeleton, flat)
        offsets = _joint_major_offsets(skeleton, flat)
    for level in skeleton._levels:
        parents = skeleton.parents[level]
        rotations[level] = rotations[parents] @ rotations[level]
        if positions is not None:
            positions[level] = positions[parents] + (rotations[level] @ offsets[level][..., None])[..., 0]
    return (
        _batch_last(rotations, batch),
        None if positions is None else _batch_last(positions, batch),
    )


def _joint_major_offsets(skeleton: Skeleton, flat: np.ndarray) -> np.ndarray:
    """Bone vectors in each bone's rest frame: ``(J, 1, 3)``, or ``(J, B, 3)`` with t/l dofs."""
    plan = skeleton._plan
    if not any(translation or length for j, (_, _, translation, length) in enumerate(plan) if j > 0):
        return skeleton.offsets[:, None, :]
    offsets = np.repeat(skeleton.offsets[:, None, :], flat.shape[0], axis=1)
    for j, (_, _, translation, length_column) in enumerate(plan):
        if j == 0:
            continue
        if length_column is not None:
            offsets[j] += flat[:, length_column, None] * skeleton.directions[j]
        if translation:
            # Bone translation dofs move the bone in its own axis frame: R_k C_k t.
            t = np.zeros((flat.shape[0], 3))
            for column, axis in translation:
                t[:, axis] = flat[:, column]
            offsets[j] += t @ skeleton.axes[j].T
    return offsets


def global_rotations(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """World rotation of every bone relative to the rest pose, ``R_k = R_parent L_k``.

    ``(..., D)`` dofs in, ``(..., J, 3, 3)`` out. See also ``forward_kinematics``.
    """
    return _walk(skeleton, dofs, want_positions=False)[0]


def forward_kinematics(skeleton: Skeleton, dofs: np.ndarray, *, file_units: bool = False) -> np.ndarray:
    """Bone end points for every frame, in metres, world frame (CMU viewer convention).

    ``forward_kinematics(skel, motion.dofs)`` with ``dofs`` of shape ``(T, skel.n_dofs)``
    returns ``(T, J, 3)``, joint ``j`` being the end of bone ``skel.names[j]`` (``root``: its
    position); ``file_units=True`` gives ASF length units instead of metres. Raises
    ``ValueError`` if ``dofs`` does not have ``skel.n_dofs`` columns.

    See also: ``global_rotations`` (same walk, rotations only).
    """
    positions = _walk(skeleton, dofs, want_positions=True)[1]
    assert positions is not None
    return positions / skeleton.unit_m if file_units else positions


def fk(skeleton: Skeleton, dofs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (..., J, 3) metres, rotations (..., J, 3, 3))`` in one walk."""
    rotations, positions = _walk(skeleton, dofs, want_positions=True)
    assert positions is not None
    return positions, rotations


# ---------------------------------------------------------------------- inverse: rotations -> dofs


def dofs_from_dof_rotations(
    skeleton: Skeleton,
    rotations: np.ndarray,
    root_translation: np.ndarray | None = None,
    *,
    clip_to_limits: bool = False,
) -> np.ndarray:
    """Dofs whose ``dof_rotations`` are closest to ``rotations`` ``(..., J, 3, 3)``.

    Exact (``dof_rotations(skel, result) == rotations``) when each rotation lies in the family its
    bone's dof axes can make (always for three dofs); else each bone gets the closest angles of
    its own axes (``rotations.project_to_axes``). ``root_translation`` ``(..., 3)`` metres fills
    the root's t channels (zeros if None). ``clip_to_limits`` clips to the ASF limits.
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    if rotations.shape[-3:] != (skeleton.n_joints, 3, 3):
        raise ValueError(f"rotations must have shape (..., {skeleton.n_joints}, 3, 3), got {rotations.shape}")
    batch = rotations.shape[:-3]
    dofs = np.zeros(batch + (skeleton.n_dofs,))
    for j, (order, columns, translation, _) in enumerate(skeleton._plan):
        if order:
            dofs[..., columns] = project_to_axes(rotations[..., j, :, :], order)
        if j == 0 and root_translation is not None:
            root_translation = np.asarray(root_translation, dtype=np.float64)
            for column, axis in translation:
                dofs[..., column] = root_translation[..., axis] - skeleton.root_position[axis]
    if clip_to_limits:
        dofs = clip_dofs(skeleton, dofs)
    return dofs


def dofs_from_local_rotations(
    skeleton: Skeleton, rotations: np.ndarray, root_translation: np.ndarray | None = None, **options
) -> np.ndarray:
    """The inverse of ``local_rotations``: ``M_k = C_k^T L_k C_k``, then per-bone Euler dofs."""
    rotations = np.asarray(rotations, dtype=np.float64)
    axes = skeleton.axes
    return dofs_from_dof_rotations(skeleton, np.swapaxes(axes, -1, -2) @ rotations @ axes, root_translation, **options)


def dofs_from_global_rotations(
    skeleton: Skeleton, rotations: np.ndarray, root_translation: np.ndarray | None = None, **options
) -> np.ndarray:
    """The inverse of ``global_rotations``: ``L_k = R_parent^T R_k``, then per-bone dofs.

    ``root_translation`` ``(..., 3)`` is the root position in metres (world frame).
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    parents = skeleton.parents.copy()
    parent_rotations = rotations[..., np.maximum(parents, 0), :, :]
    local = np.swapaxes(parent_rotations, -1, -2) @ rotations
    local[..., 0, :, :] = rotations[..., 0, :, :]
    return dofs_from_local_rotations(skeleton, local, root_translation, **options)


def clip_dofs(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """``dofs`` clipped to the skeleton's limits (a copy)."""
    return np.clip(dofs, skeleton.limits[:, 0], skeleton.limits[:, 1])


def root_positions(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """``(..., 3)`` root positions in metres (``root_position`` plus the root's t channels)."""
    dofs = _check_dofs(skeleton, dofs)
    out = np.broadcast_to(skeleton.root_position, dofs.shape[:-1] + (3,)).copy()
    for column, axis in skeleton._plan[0][2]:
        out[..., axis] += dofs[..., column]
    return out


# ---------------------------------------------------------------------- retargeting


def retarget(motion: Motion, target: Skeleton, *, scale_root: bool = True) -> Motion:
    """``motion`` moved onto ``target``, a skeleton of the same topology and bone names.

    Every bone keeps its world rotation relative to the rest pose (so the pose reads the same
    whatever the axis conventions of the two ASF files), re-expressed in the target's dof axes;
    the root trajectory is scaled by the ratio of the legs' lengths (``scale_root``), so that
    steps keep their contacts on a longer or shorter performer.
    """
    source = motion.skeleton
    missing = [name for name in target.names if name not in source._index]
    if missing or len(target.names) != len(source.names):
        raise ValueError(f"retarget needs the same bones; target has {' '.join(missing) or 'a different count'}")
    order = [source.index(name) for name in target.names]
    rotations = global_rotations(source, motion.dofs)[:, order]
    roots = root_positions(source, motion.dofs)
    if scale_root:
        roots = roots * (_leg_length(target) / max(_leg_length(source), 1e-9))
    dofs = dofs_from_global_rotations(target, rotations, roots)
    return Motion(target, dofs, motion.fps)


def _leg_length(skeleton: Skeleton) -> float:
    """Rest height of the root above the lowest joint (hip height), metres."""
    rest = skeleton.rest_positions()
    return float(rest[0, 1] - rest[:, 1].min())


# ---------------------------------------------------------------------- files


def default_fps(path: str | Path) -> float:
    """CMU's rate for a clip file name: 60 fps for subjects 60 and 61, else 120 (DESIGN.md)."""
    match = re.match(r"(\d+)_\d+\.amc", Path(path).name, flags=re.IGNORECASE)
    return 60.0 if match and match.group(1) in _CMU_60FPS_SUBJECTS else CMU_FPS


# AMC has no rate field; the AMC files videomocap writes say theirs in a comment, which every
# reader skips (``#`` lines) and ``load_amc`` reads back, so that a 30 fps capture is not taken
# for a 120 fps CMU clip by ``export``, ``info`` or ``view``
_RATE_COMMENT = re.compile(r"#\s*frame rate:?\s*([0-9]+(?:\.[0-9]*)?)\s*fps\b", flags=re.IGNORECASE)


def rate_comment(fps: float) -> str:
    """The AMC comment line that records ``fps``: ``# frame rate: 30 fps``."""
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"a frame rate must be positive, got {fps!r}")
    return f"# frame rate: {float(fps):g} fps"


def stated_fps(comments: Sequence[str]) -> float | None:
    """The rate an AMC's comments state (``rate_comment``), or None."""
    for comment in comments:
        match = _RATE_COMMENT.match(comment.strip())
        if match and float(match.group(1)) > 0:
            return float(match.group(1))
    return None


def load_asf(path: str | Path) -> Skeleton:
    """Read an ASF file (``.gz`` too) into a ``Skeleton``; ``FormatError`` on bad input."""
    asf = acclaim.read_asf(path)
    try:
        return Skeleton.from_asf(asf)
    except FormatError as error:
        raise FormatError(path, None, error.reason) from None


def load_amc(path: str | Path, skeleton: Skeleton, fps: float | None = None) -> Motion:
    """Read an AMC file onto ``skeleton``; ``fps`` defaults to the rate its comments state
    (``rate_comment``, as videomocap writes it), else CMU's (``default_fps``)."""
    amc = acclaim.read_amc(path)
    return Motion.from_amc(skeleton, amc, fps or stated_fps(amc.comments) or default_fps(path), path=path)


def save_asf(path: str | Path, skeleton: Skeleton) -> None:
    """Write ``skeleton`` as a CMU-layout ASF, atomically."""
    acclaim.write_asf(path, skeleton.to_asf())


def save_amc(path: str | Path, motion: Motion) -> None:
    """Write ``motion`` as a CMU-layout AMC (degrees), atomically, streaming frames."""
    acclaim.write_amc(path, motion.to_amc())


def find_asf(amc_path: str | Path) -> Path:
    """The ASF beside an AMC: ``SUBJECT.asf`` for ``SUBJECT_TRIAL.amc`` (CMU), or the only one.

    Raises ``FileNotFoundError`` naming what was tried.
    """
    amc_path = Path(amc_path)
    folder = amc_path.parent
    stem = amc_path.name.split(".amc")[0]
    tried = []
    candidates = [stem, stem.split("_")[0]]
    for candidate in candidates:
        for suffix in (".asf", ".asf.gz", ".ASF"):
            path = folder / f"{candidate}{suffix}"
            tried.append(path.name)
            if path.exists():
                return path
    found = sorted(folder.glob("*.asf")) + sorted(folder.glob("*.asf.gz"))
    if len(found) == 1:
        return found[0]
    raise FileNotFoundError(f"no ASF for {amc_path} (tried {', '.join(tried)} in {folder}); pass --asf")
