"""Articulated fitting of a capsule body on a CMU skeleton to depth points (the Kinect path).

The model (``fitting.body_model``) is the capsule proxy of ``videomocap.body.Body`` (27
capsules fitted to the skinned MakeHuman mesh) and a sample of its surface, both per bone so
that bone lengths and the body's girth are parameters.

Per frame, a Levenberg-Marquardt solve over the skeleton's visible dofs (root, spine, neck,
head, clavicles, arms to the elbows, legs to the feet) minimises (Ganapathi et al. 2012, Wei,
Zhang and Chai 2012):

- **data** (ICP-like): each observed point's signed distance to the surface of its nearest
  capsule (Huber, outliers down-weighted);
- **free space / silhouette**: points sampled on the camera-facing side of every capsule must
  not lie in front of what the sensor saw along their ray (one-sided), nor project outside the
  person's silhouette (pulled to the nearest silhouette pixel, a distance transform) unless
  something nearer than them was seen there (an occluder hides them);
- **temporal**: closeness to the constant-velocity prediction from the previous frames;
- **observed joints** (optional, a depth joint detector's per-frame ASF bone ends with
  confidences): the model's bone ends minus the observations, confidence-weighted, Huber;
- **joint limits**: the ASF limits, as a one-sided quadratic penalty;
- **pose prior** (optional): any ``pose_term(dofs) -> (residuals, jacobian)`` plugs in
  (``prior_pose_term`` wraps the project's prior); the learned motion prior then smooths the
  whole track (``capture_depth``).

With observed joints the joints set the global configuration and the surface terms refine
it: a new or lost track starts by inverse kinematics to them (no heading search; tried with
the detector's labels and with their mirror, since depth barely tells front from back: the
clearly cheaper start wins, else the one facing the camera, and the track keeps reading the
detector that way), each
tracked frame first takes a few IK iterations on them (a limb far from its joints swings
there unhindered by the surface terms' local minima), a limb whose left and right the detector
swapped against the track is swapped back for that frame, and a track that disagrees with
the detector for ``joint_reinit_frames`` frames in a row starts again from it. Without joints
a track starts from ``init_headings`` headings and competing hypotheses (front/back and
left/right stay ambiguous: the weak path).

Bone lengths are fitted too (group scales: spine, neck, head, hips, thighs, shins, feet,
clavicles, arms; plus the girth) over the first ``calibration_frames`` and
then frozen at their running mean: metric lengths from the depth data. While they are fitted
they are drawn to an anchor (``anchor_std``): the stature's ratio at the start, then per long
bone group the median of the observed joints' own bone lengths, so that a clip whose first
seconds fit badly cannot shrink or stretch the performer frame by frame.

open3d is imported only here (``point_cloud``, ``fit_plane_open3d``); the floor RANSAC itself is
seeded numpy, so a capture is repeatable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from videomocap.body import Body
from videomocap.fitting.body_model import CapsuleBody, Kinematics, SurfaceModel
from videomocap.fitting.segmentation import Plane, Segmentation, dilate, nearest_set_pixel
from videomocap.rotations import cross
from videomocap.skeleton import Skeleton

# The dofs the fitter moves; the others (wrists, hands, fingers, toes) stay at zero: a
# 320 x 240 depth image does not resolve them.
FITTED_BONES = (
    "root",
    "lowerback",
    "upperback",
    "thorax",
    "lowerneck",
    "upperneck",
    "head",
    "lclavicle",
    "rclavicle",
    "lhumerus",
    "rhumerus",
    "lradius",
    "rradius",
    "lfemur",
    "rfemur",
    "ltibia",
    "rtibia",
    "lfoot",
    "rfoot",
)

# Observed joints the joint term uses: the ends of the fitted bones (and of the hip bones, rigid
# on the root); wrists, hands and toes move with dofs the fitter leaves at zero.
JOINT_TERM_BONES = FITTED_BONES + ("lhipjoint", "rhipjoint")

# Left/right pairs of the joint term's bones, per limb group (a detector's swaps come per limb).
SWAP_GROUPS = (
    ("hipjoint", "femur", "tibia", "foot"),
    ("clavicle", "humerus", "radius"),
)

# Bone-length groups (left and right share a scale); bones not listed follow the group named.
LENGTH_GROUPS: dict[str, tuple[str, ...]] = {
    "spine": ("lowerback", "upperback", "thorax"),
    "neck": ("lowerneck", "upperneck"),
    "head": ("head",),
    "hips": ("lhipjoint", "rhipjoint"),
    "thigh": ("lfemur", "rfemur"),
    "shin": ("ltibia", "rtibia"),
    "foot": ("lfoot", "rfoot", "ltoes", "rtoes"),
    "clavicle": ("lclavicle", "rclavicle"),
    # the whole arm scales as one: neither the depth (thin, often merged with the torso) nor a
    # detector's wrists (drawn towards the elbow) measure a forearm on its own well
    "arm": (
        "lhumerus", "rhumerus", "lradius", "rradius", "lwrist", "rwrist",
        "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb",
    ),  # fmt: skip
}


# ----------------------------------------------------------------------------- open3d helpers


def point_cloud(depth: np.ndarray, intrinsics, *, stride: int = 1):
    """An ``open3d.geometry.PointCloud`` (camera frame, metres) of ``depth (H, W)`` float32
    metres (NaN = none), every ``stride``-th pixel."""
    import open3d as o3d

    image = np.nan_to_num(depth, nan=0.0).astype(np.float32)
    camera = o3d.camera.PinholeCameraIntrinsic(
        intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    )
    return o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(image), camera, depth_scale=1.0, depth_trunc=20.0, stride=stride
    )


def fit_plane_ransac(
    points: np.ndarray, *, threshold: float = 0.025, iterations: int = 300, min_fraction: float = 0.2, seed: int = 0
) -> Plane | None:
    """The dominant plane of ``points (N, 3)`` metres by RANSAC, refined by least squares on
    its inliers; None when it holds under ``min_fraction`` of them. Seeded numpy (open3d's
    ``segment_plane`` is multi-threaded and not repeatable): the same points give the same plane."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 50:
        return None
    rng = np.random.default_rng(seed)
    if len(points) > 6000:
        points = points[rng.choice(len(points), 6000, replace=False)]
    triples = points[rng.integers(0, len(points), (iterations, 3))]  # (I, 3, 3)
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-9
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("ij,ij->i", normals, triples[good, 0])
    counts = (np.abs(points @ normals.T + offsets) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = points[np.abs(points @ normals[best] + offsets[best]) < threshold]
    if len(inliers) < min_fraction * len(points):
        return None
    centre = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][2]
    offset = -float(normal @ centre)
    if offset < 0:
        normal, offset = -normal, -offset
    return Plane(normal, offset)


def fit_plane_open3d(points: np.ndarray, *, threshold: float = 0.025, iterations: int = 300) -> Plane:
    """open3d's ``segment_plane`` on ``points (N, 3)`` (a cross-check of ``fit_plane_ransac``)."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    model, _ = cloud.segment_plane(distance_threshold=threshold, ransac_n=3, num_iterations=iterations)
    normal = np.asarray(model[:3], dtype=np.float64)
    scale = np.linalg.norm(normal)
    normal, offset = normal / scale, float(model[3]) / scale
    return Plane(-normal, -offset) if offset < 0 else Plane(normal, offset)


# ----------------------------------------------------------------------------- settings and results


@dataclass(frozen=True)
class DepthFitSettings:
    """Knobs of the depth fitter (metres, radians). ``points``: observed points used per frame
    (a fixed-seed subsample); ``iterations`` per tracked frame, ``init_iterations`` per start on
    the first frame (``init_headings`` of them); the ``*_std`` are each term's scale (a residual
    of one std costs 1/2); ``calibration_frames``: frames over which bone lengths are fitted."""

    model: str = "surface"
    surface_points: int = 1500
    points: int = 300
    iterations: int = 5
    lm_tries: int = 3
    init_iterations: int = 15
    coarse_iterations: int = 6
    init_headings: int = 8
    facing_preference: float = 0.3
    data_std: float = 0.015
    data_weight: float = 100.0
    huber: float = 0.03
    outlier: float = 0.2
    silhouette_std: float = 0.04
    free_space_std: float = 0.02
    free_space_margin: float = 0.05
    occlusion_margin: float = 0.1
    samples_per_capsule: int = 4
    surface_samples: int = 250
    temporal_angle_std: float = 0.25
    temporal_root_std: float = 0.08
    limit_std: float = 0.05
    limit_slack: float = 0.15
    rest_std: float = 2.0
    spine_rest_std: float = 0.6
    length_std: float = 0.08
    # the lengths' anchor: the start's stature ratio, then the observed joints' own bone
    # lengths (median over the calibration frames so far) once ``anchor_min`` frames gave them
    anchor_std: float = 0.05
    anchor_min: int = 5
    calibration_frames: int = 45
    fit_lengths: bool = True
    max_failures: int = 5
    max_rms: float = 0.07
    hypotheses: int = 3
    hypothesis_frames: int = 8
    # observed 3D joints (a depth joint detector): weight, scale and Huber knee of their term,
    # the lowest confidence used, how many confident ones a start by IK needs, and when the
    # track is re-initialised from them (median disagreement, for that many frames in a row)
    joint_weight: float = 100.0
    joint_std: float = 0.03
    joint_huber: float = 0.06
    joint_min_confidence: float = 0.3
    joint_init_min: int = 8
    joint_init_iterations: int = 8
    joint_reinit_distance: float = 0.15
    joint_reinit_worst: float = 0.3
    joint_gate_margin: float | None = 0.1
    joint_reinit_frames: int = 3
    joint_ik_iterations: int = 2
    # a start by IK tries the detector's labels and their mirror (the person facing the other
    # way: depth alone barely tells front from back); the clearly cheaper one wins, else the one
    # facing the camera (as the Kinect SDK assumes): ``facing_margin`` relative cost. 0.25: the
    # widest that keeps every val start right (a true back view there costs at least 1.40 x
    # less than its mirror; 0.3 broke 02_05); the detector, trained on synthetic depth only,
    # often prefers the back view of a real performer who faces the sensor by 10-30 %
    facing_margin: float = 0.25
    # with joints the surface terms only refine: fewer points and iterations per tracked frame
    joint_points: int = 200
    joint_iterations: int = 3
    # per-frame joints are noisy: a tighter constant-velocity term while they steer
    joint_temporal_angle_std: float = 0.05
    joint_temporal_root_std: float = 0.02
    joint_ik_temporal_scale: float = 4.0


@dataclass(frozen=True)
class FitResult:
    """One frame's fit: ``dofs (D,)`` (radians, metres; world frame of the segmentation),
    ``cost`` (mean squared data residual, metres^2), ``n_points`` used, ``fitted`` (a pose was
    fitted to enough points), ``rms`` data residual metres."""

    dofs: np.ndarray
    cost: float
    rms: float
    n_points: int
    fitted: bool


# ----------------------------------------------------------------------------- the fitter


PoseTerm = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class _State:
    dofs: np.ndarray | None = None
    velocity: np.ndarray | None = None
    scales: np.ndarray | None = None
    girth: float = 1.0
    scale_sum: np.ndarray | None = None
    girth_sum: float = 0.0
    calibrated_frames: int = 0
    anchor: np.ndarray | None = None  # group scales the lengths are drawn to while calibrating
    measured: dict = None  # group -> the observed joints' length ratios, per calibration frame
    failures: int = 0
    frame: int = 0
    score: float = 0.0
    disagreement: int = 0  # frames in a row the track and the observed joints disagree
    mirrored: bool = False  # the track reads the detector's left and right exchanged
    reinitialised: int = 0  # starts again from the observed joints
    trail: list = None  # FitResults of this hypothesis while hypotheses compete


def _copy_state(state: _State) -> _State:
    return replace(
        state,
        dofs=None if state.dofs is None else state.dofs.copy(),
        velocity=None if state.velocity is None else state.velocity.copy(),
        scales=None if state.scales is None else state.scales.copy(),
        scale_sum=None if state.scale_sum is None else np.array(state.scale_sum, dtype=float),
        anchor=None if state.anchor is None else state.anchor.copy(),
        measured=None if state.measured is None else {k: list(v) for k, v in state.measured.items()},
    )


class DepthFitter:
    """Track one person: ``fit(segmentation, intrinsics, depth)`` per frame -> ``FitResult``.

    ``template``: the CMU skeleton whose topology, directions and limits are kept (its lengths
    are the start of the length fit); ``body``: the ``Body`` on it (built when None; ~2 s);
    ``pose_term``: an optional prior residual (see the module docstring); ``settings``.
    ``skeleton`` is the template with the fitted lengths (frozen after calibration).
    """

    def __init__(
        self,
        template: Skeleton,
        *,
        body: Body | None = None,
        settings: DepthFitSettings | None = None,
        pose_term: PoseTerm | None = None,
        lengths: np.ndarray | None = None,
        joint_names: tuple[str, ...] | None = None,
    ):
        self.template = template
        self.settings = settings or DepthFitSettings()
        body = body or Body.from_skeleton(template)
        self.capsules = CapsuleBody.from_body(body)
        self.surface = SurfaceModel.from_body(body, self.settings.surface_points)
        self.kinematics = Kinematics(template)
        self.pose_term = pose_term
        s = template
        fitted_joints = {s.index(name) for name in FITTED_BONES}
        self.active = np.array([c for c, (j, _) in enumerate(s.channels) if j in fitted_joints])
        self.translation_columns = np.array([c for c in self.active if s.channels[c][1][0] == "t"])
        self.group_names = tuple(LENGTH_GROUPS)
        self.group_of_joint = np.full(s.n_joints, -1)
        for g, names in enumerate(LENGTH_GROUPS.values()):
            for name in names:
                self.group_of_joint[s.index(name)] = g
        self.base_lengths = template.lengths.copy()
        self._fixed_lengths = None if lengths is None else np.asarray(lengths, dtype=np.float64)
        self._group_onehot = np.zeros((s.n_joints, len(self.group_names)))
        grouped = self.group_of_joint >= 0
        self._group_onehot[np.flatnonzero(grouped), self.group_of_joint[grouped]] = 1.0
        strict = self.kinematics.ancestors.copy()
        strict[np.arange(s.n_joints), np.arange(s.n_joints)] = False
        self._strict_ancestors = strict.astype(np.float64)
        # per joint and fitted dof: does the dof move the joint's bone (an ancestor or itself)
        self._ancestor_of_column = self.kinematics.ancestors[:, self.kinematics.joint_of_column[self.active]].astype(
            np.float64
        )
        self._translation_slots = np.array([i for i, c in enumerate(self.active) if s.channels[c][1][0] == "t"])
        self._translation_axes = np.array(
            ["xyz".index(s.channels[c][1][1]) for c in self.active if s.channels[c][1][0] == "t"]
        )
        self._set_joint_names(joint_names)
        self.state = _State()
        self._hypotheses: list[_State] | None = None
        self._hypothesis_frames = 0
        self._settled: list[FitResult] | None = None
        self._rng = np.random.default_rng(0)
        limits = template.limits[self.active]
        self._low, self._high = limits[:, 0], limits[:, 1]
        self._is_angle = np.array([s.channels[c][1][0] == "r" for c in self.active])
        stiff = {
            s.index(n)
            for n in ("lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle", "rclavicle")
        }
        self._rest_std = np.array(
            [
                np.inf if j == 0 else (self.settings.spine_rest_std if j in stiff else self.settings.rest_std)
                for j in (s.channels[c][0] for c in self.active)
            ]
        )

    def _set_joint_names(self, joint_names: tuple[str, ...] | None) -> None:
        """Which of the observed joints (named by ASF bone) the joint term uses, their skeleton
        indices, and per swap group the permutation that exchanges their left and right."""
        s = self.template
        self.joint_names = None if joint_names is None else tuple(joint_names)
        if joint_names is None:
            self._joint_use = np.zeros(0, dtype=int)
            self._joint_bones = np.zeros(0, dtype=int)
            self._joint_swaps = []
            self._length_chains = {}
            self._mirror_slot = np.zeros(0, dtype=int)
            return
        unknown = [name for name in joint_names if name not in s.names]
        if unknown:
            raise ValueError(f"joint_names: {unknown} are not bones of the template skeleton")
        use = [k for k, name in enumerate(joint_names) if name in JOINT_TERM_BONES]
        self._joint_use = np.array(use, dtype=int)
        self._joint_bones = np.array([s.index(joint_names[k]) for k in use], dtype=int)
        self._length_chains = self._chains(set(self._joint_bones.tolist()))
        position = {joint_names[k]: n for n, k in enumerate(use)}
        # per joint-term slot, the slot of its mirror joint (lfemur <-> rfemur; itself if none)
        mirror = [{"l": "r", "r": "l"}.get(joint_names[k][0], "") + joint_names[k][1:] for k in use]
        self._mirror_slot = np.array([position.get(m, n) for n, m in enumerate(mirror)], dtype=int)
        self._joint_swaps = []
        for group in SWAP_GROUPS:
            pairs = [
                (position["l" + b], position["r" + b]) for b in group if "l" + b in position and "r" + b in position
            ]
            if pairs:
                perm = np.arange(len(use))
                for a, b in pairs:
                    perm[a], perm[b] = b, a
                self._joint_swaps.append(perm)

    def _chains(self, observed: set[int]) -> dict[int, list[tuple[int, int, float]]]:
        """Per length group, the ``(start joint, end joint, template length)`` of the long
        bones whose both ends are observed: thighs, shins, clavicles, upper arms (the arm's
        scale: a detector's wrists sit too near the elbow)
        (the spine's and neck's short bones bend as a chain, and a detector's few centimetres
        of noise would swamp each alone: the surface fits those)."""
        s = self.template
        chains: dict[int, list[tuple[int, int, float]]] = {}
        for group, bones in (
            ("thigh", ("lfemur", "rfemur")),
            ("shin", ("ltibia", "rtibia")),
            ("clavicle", ("lclavicle", "rclavicle")),
            ("arm", ("lhumerus", "rhumerus")),
        ):
            for name in bones:
                end = s.index(name)
                start = int(s.parents[end])
                if end in observed and start in observed:
                    chains.setdefault(self.group_names.index(group), []).append((start, end, self.base_lengths[end]))
        return chains

    # -------------------------------------------------------------- lengths

    @property
    def starting(self) -> bool:
        """No track yet (or it was lost): the next fit starts one."""
        return self.state.dofs is None

    @property
    def competing(self) -> bool:
        """Start hypotheses are being tracked side by side: the frames since the start may still
        be rewritten (``pop_settled``)."""
        return bool(self._hypotheses)

    @property
    def calibrating(self) -> bool:
        return (
            self._fixed_lengths is None
            and self.settings.fit_lengths
            and self.state.calibrated_frames < self.settings.calibration_frames
        )

    def lengths(self, scales: np.ndarray | None = None) -> np.ndarray:
        """Bone lengths ``(J,)`` metres for group ``scales (G,)`` (default: the current ones)."""
        if self._fixed_lengths is not None and scales is None:
            return self._fixed_lengths
        scales = self._scales() if scales is None else scales
        factor = np.where(self.group_of_joint >= 0, scales[np.maximum(self.group_of_joint, 0)], 1.0)
        return self.base_lengths * factor

    def _scales(self) -> np.ndarray:
        st = self.state
        if st.scales is None:
            return np.ones(len(self.group_names))
        if not self.calibrating and st.scale_sum is not None and st.calibrated_frames:
            return st.scale_sum / st.calibrated_frames
        return st.scales

    def _girth(self) -> float:
        st = self.state
        if not self.calibrating and st.calibrated_frames:
            return st.girth_sum / st.calibrated_frames
        return st.girth

    @property
    def skeleton(self) -> Skeleton:
        """The template with the fitted bone lengths."""
        return self.template.with_lengths(self.lengths())

    def freeze_lengths(self) -> np.ndarray:
        """Stop fitting lengths now (their running mean from here on); returns them ``(J,)``.
        Before ``calibration_frames`` fitted frames (a short clip, a person soon hidden) the mean
        is over the calibrated frames after the first third of the calibration window, as at its
        end, not the last frame's (which may have seen only part of the person)."""
        st = self.state
        if self._fixed_lengths is None and self.calibrating and st.scale_sum is not None:
            n = st.calibrated_frames - self.settings.calibration_frames // 3
            self._fixed_lengths = self.lengths(st.scale_sum / max(n, 1))
        else:
            self._fixed_lengths = self.lengths()
        return self._fixed_lengths

    # -------------------------------------------------------------- model evaluation

    def _capsule_ends(self, dofs, lengths, girth):
        positions, rotations, axes, pivots = self.kinematics.pose(dofs, lengths)
        cb = self.capsules
        bones = cb.bones
        parents = self.template.parents[bones]
        starts = np.where((parents >= 0)[:, None], positions[np.maximum(parents, 0)], positions[0])
        dirs = self.template.directions[bones]
        local = (
            cb.along[..., None] * (lengths[bones][:, None, None] * dirs[:, None, :]) + girth * cb.across
        )  # (C, 2, 3)
        ends = starts[:, None, :] + np.einsum("cij,cej->cei", rotations[bones], local)
        return positions, rotations, axes, pivots, ends

    def _point_jacobian(self, q, bone, along, across_rot, positions, rotations, axes, pivots, lengths, with_lengths):
        """d q / d params for points ``q (N, 3)`` on bones ``bone (N,)``: ``(N, P, 3)``."""
        active = self.active
        omega = axes[active]  # (A, 3)
        A = len(active)
        # omega x (q - pivot) = S(omega) q - omega x pivot, every (point, dof) pair in one product
        skew = np.zeros((3, A, 3))
        skew[2, :, 1], skew[1, :, 2] = -omega[:, 0], omega[:, 0]
        skew[0, :, 2], skew[2, :, 0] = -omega[:, 1], omega[:, 1]
        skew[1, :, 0], skew[0, :, 1] = -omega[:, 2], omega[:, 2]
        dq = (q @ skew.reshape(3, A * 3)).reshape(len(q), A, 3)
        dq -= cross(omega, pivots[active])[None]
        dq *= self._ancestor_of_column[bone][..., None]
        dq[:, self._translation_slots, self._translation_axes] = 1.0
        if not with_lengths:
            return dq
        # d q / d L_m: the bone's world direction for bones above q's bone, the fraction along
        # it for q's own bone; summed per length group (scaled by the template lengths)
        coefficient = self._strict_ancestors[bone] * self.base_lengths[None, :]
        coefficient[np.arange(len(q)), bone] = along * self.base_lengths[bone]
        world_dirs = np.einsum("jab,jb->ja", rotations, self.template.directions)  # (J, 3)
        per_group = (self._group_onehot[:, :, None] * world_dirs[:, None, :]).reshape(len(world_dirs), -1)
        dl = (coefficient @ per_group).reshape(len(q), -1, 3)
        return np.concatenate([dq, dl, across_rot[:, None, :]], axis=1)

    def _residuals(self, x, ctx, with_jacobian=True):
        """Stacked weighted residuals and Jacobian for parameters ``x`` (active dofs, then
        group scales and girth while calibrating)."""
        st = self.settings
        A = len(self.active)
        dofs = ctx["base"].copy()
        dofs[self.active] = x[:A]
        calibrate = ctx["calibrate"]
        if calibrate:
            scales, girth = x[A:-1], x[-1]
        else:
            scales, girth = None, ctx["girth"]
        lengths = self.lengths(scales) if calibrate else ctx["lengths"]
        rows, jacs = [], []
        if self.settings.model == "surface" or ctx.get("ik_only"):
            positions, rotations, axes, pivots = self.kinematics.pose(dofs, lengths)
        else:
            positions, rotations, axes, pivots, ends = self._capsule_ends(dofs, lengths, girth)
            radii = self.capsules.radii * girth
        if ctx.get("ik_only"):  # a start by inverse kinematics: the joints and regularisers alone
            self._joint_rows(ctx, with_jacobian, positions, rotations, axes, pivots, lengths, calibrate, rows, jacs)
            return self._regularisers(x, ctx, with_jacobian, dofs, calibrate, rows, jacs)

        if self.settings.model == "surface":
            return self._surface_residuals(
                x, ctx, with_jacobian, dofs, lengths, girth, calibrate, positions, rotations, axes, pivots
            )
        # data: point to nearest capsule surface
        points = ctx["points"]
        e0, e1 = ends[:, 0], ends[:, 1]
        d = e1 - e0
        dd = np.maximum(np.einsum("ci,ci->c", d, d), 1e-12)
        t = np.clip(np.einsum("nci,ci->nc", points[:, None, :] - e0[None], d) / dd, 0.0, 1.0)
        closest = e0[None] + t[..., None] * d[None]
        diff = points[:, None, :] - closest
        dist = np.linalg.norm(diff, axis=-1)
        signed = dist - radii[None, :]
        nearest = np.argmin(signed, axis=1)
        n_idx = np.arange(len(points))
        r = signed[n_idx, nearest]
        normal = diff[n_idx, nearest] / np.maximum(dist[n_idx, nearest], 1e-9)[:, None]
        ctx["last_rms"] = float(np.sqrt(np.mean(np.minimum(r * r, st.outlier**2)))) if len(r) else np.inf
        a = np.abs(r)
        weight = np.where(a < st.huber, 1.0, st.huber / np.maximum(a, 1e-9))
        weight = np.where(a > st.outlier, weight * 0.05, weight)
        scale = np.sqrt(weight * st.data_weight / len(points)) / st.data_std
        rows.append(r * scale)
        if with_jacobian:
            cap = nearest
            bone = self.capsules.bones[cap]
            tt = t[n_idx, cap]
            along = (1 - tt) * self.capsules.along[cap, 0] + tt * self.capsules.along[cap, 1]
            across = (1 - tt)[:, None] * self.capsules.across[cap, 0] + tt[:, None] * self.capsules.across[cap, 1]
            across_rot = np.einsum("nij,nj->ni", rotations[bone], across)
            q = closest[n_idx, cap]
            dq = self._point_jacobian(
                q, bone, along, across_rot, positions, rotations, axes, pivots, lengths, calibrate
            )
            jac = -np.einsum("npi,ni->np", dq, normal)
            if calibrate:
                jac[:, -1] -= self.capsules.radii[cap]
            jacs.append(jac * scale[:, None])

        # free space and silhouette: samples on the camera-facing side of each capsule
        K = st.samples_per_capsule
        ts = np.linspace(0.0, 1.0, K)
        axis_points = (e0[:, None, :] + ts[None, :, None] * d[:, None, :]).reshape(-1, 3)  # (C K, 3)
        cap_of = np.repeat(np.arange(len(ends)), K)
        R, tvec = ctx["world_from_camera"][:, :3], ctx["world_from_camera"][:, 3]
        view = axis_points - ctx["camera_world"]
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        front = axis_points - radii[cap_of][:, None] * view
        cam = (front - tvec) @ R  # camera frame
        intr = ctx["intrinsics"]
        z = np.maximum(cam[:, 2], 1e-3)
        u = intr.fx * cam[:, 0] / z + intr.cx
        v = intr.fy * cam[:, 1] / z + intr.cy
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        inside_image = (ui >= 0) & (ui < intr.width) & (vi >= 0) & (vi < intr.height) & (cam[:, 2] > 0.1)
        ui_c, vi_c = np.clip(ui, 0, intr.width - 1), np.clip(vi, 0, intr.height - 1)
        in_mask = ctx["mask_dilated"][vi_c, ui_c] & inside_image
        observed = ctx["depth"][vi_c, ui_c]
        sil = inside_image & ~in_mask
        with np.errstate(invalid="ignore"):
            free = in_mask & np.isfinite(observed) & (cam[:, 2] < observed - st.free_space_margin)
        n_samples = len(front)
        sel_sil = np.flatnonzero(sil)
        sel_free = np.flatnonzero(free)
        if len(sel_sil):
            iy = ctx["nearest_rows"][vi_c[sel_sil], ui_c[sel_sil]]
            ix = ctx["nearest_cols"][vi_c[sel_sil], ui_c[sel_sil]]
            ax = (ix - intr.cx) / intr.fx
            ay = (iy - intr.cy) / intr.fy
            rx = cam[sel_sil, 0] - ax * cam[sel_sil, 2]
            ry = cam[sel_sil, 1] - ay * cam[sel_sil, 2]
            s = np.sqrt(st.data_weight / n_samples) / st.silhouette_std
            res = np.concatenate([rx, ry])
            a = np.abs(res)
            hw = np.sqrt(np.where(a < 0.05, 1.0, 0.05 / np.maximum(a, 1e-9)))
            rows.append(res * s * hw)
        if len(sel_free):
            res = cam[sel_free, 2] - observed[sel_free] + st.free_space_margin
            s = np.sqrt(st.data_weight / n_samples) / st.free_space_std
            rows.append(res * s)
        if with_jacobian and (len(sel_sil) or len(sel_free)):
            sel = np.concatenate([sel_sil, sel_free])
            cap = cap_of[sel]
            bone = self.capsules.bones[cap]
            tt = ts[sel % K]
            along = (1 - tt) * self.capsules.along[cap, 0] + tt * self.capsules.along[cap, 1]
            across = (1 - tt)[:, None] * self.capsules.across[cap, 0] + tt[:, None] * self.capsules.across[cap, 1]
            across_rot = np.einsum("nij,nj->ni", rotations[bone], across)
            dq = self._point_jacobian(
                front[sel], bone, along, across_rot, positions, rotations, axes, pivots, lengths, calibrate
            )
            if calibrate:
                dq[:, -1, :] -= self.capsules.radii[cap][:, None] * view[sel]
            dcam = np.einsum("npi,ij->npj", dq, R)  # d(camera coords)
            n_sil = len(sel_sil)
            if n_sil:
                s = np.sqrt(st.data_weight / n_samples) / st.silhouette_std
                jx = dcam[:n_sil, :, 0] - ax[:, None] * dcam[:n_sil, :, 2]
                jy = dcam[:n_sil, :, 1] - ay[:, None] * dcam[:n_sil, :, 2]
                jacs.append(np.concatenate([jx, jy]) * (s * hw)[:, None])
            if len(sel_free):
                s = np.sqrt(st.data_weight / n_samples) / st.free_space_std
                jacs.append(dcam[n_sil:, :, 2] * s)

        self._joint_rows(ctx, with_jacobian, positions, rotations, axes, pivots, lengths, calibrate, rows, jacs)
        return self._regularisers(x, ctx, with_jacobian, dofs, calibrate, rows, jacs)

    def _surface_residuals(
        self, x, ctx, with_jacobian, dofs, lengths, girth, calibrate, positions, rotations, axes, pivots
    ):
        """The data, free-space and silhouette terms on the body surface (``SurfaceModel``):
        point-to-plane distances from each observed point to its nearest camera-facing vertex."""
        from scipy.spatial import cKDTree

        st = self.settings
        sm = self.surface
        bones = sm.bones
        parents = self.template.parents[bones]
        starts = np.where((parents >= 0)[:, None], positions[np.maximum(parents, 0)], positions[0])
        R = rotations[bones]
        across_rot = np.einsum("vij,vj->vi", R, sm.across)
        local_along = (sm.along * lengths[bones])[:, None] * np.einsum("vij,vj->vi", R, self.template.directions[bones])
        verts = starts + local_along + girth * across_rot
        normals = np.einsum("vij,vj->vi", R, sm.normals)
        view = verts - ctx["camera_world"]
        facing = np.flatnonzero(np.einsum("vi,vi->v", normals, view) < 0)
        rows, jacs = [], []
        points = ctx["points"]
        if len(facing) < 10:
            facing = np.arange(len(verts))
        tree = cKDTree(verts[facing])
        dist, nearest = tree.query(points)
        v = facing[nearest]
        n = normals[v]
        diff = points - verts[v]
        plane = np.einsum("ni,ni->n", diff, n)
        ctx["last_rms"] = float(np.sqrt(np.mean(np.minimum(dist * dist, st.outlier**2))))
        a = np.abs(dist)
        weight = np.where(a < st.huber, 1.0, st.huber / np.maximum(a, 1e-9))
        weight = np.where(a > st.outlier, weight * 0.05, weight)
        scale = np.sqrt(weight * st.data_weight / len(points)) / st.data_std
        tangent = 0.3  # a little point-to-point keeps sliding along flat patches in check
        rows.append(plane * scale)
        rows.append((diff * (tangent * scale)[:, None]).ravel())
        if with_jacobian:
            dq = self._point_jacobian(
                verts[v], bones[v], sm.along[v], across_rot[v], positions, rotations, axes, pivots, lengths, calibrate
            )
            if calibrate:
                dq[:, -1, :] = across_rot[v]
            jacs.append(-np.einsum("npi,ni->np", dq, n) * scale[:, None])
            jacs.append((-np.swapaxes(dq, 1, 2) * (tangent * scale)[:, None, None]).reshape(-1, dq.shape[1]))

        # free space and silhouette on a subsample of the facing vertices
        # away from the silhouette's grazing rim, where depth readings are missing or mixed
        cosine = -np.einsum("vi,vi->v", normals[facing], view[facing]) / np.linalg.norm(view[facing], axis=1)
        frontal = facing[cosine > 0.35]
        samples = frontal[:: max(1, len(frontal) // st.surface_samples)]
        front = verts[samples]
        Rw, tvec = ctx["world_from_camera"][:, :3], ctx["world_from_camera"][:, 3]
        cam = (front - tvec) @ Rw
        intr = ctx["intrinsics"]
        z = np.maximum(cam[:, 2], 1e-3)
        u = intr.fx * cam[:, 0] / z + intr.cx
        vv = intr.fy * cam[:, 1] / z + intr.cy
        ui, vi = np.rint(u).astype(int), np.rint(vv).astype(int)
        inside_image = (ui >= 0) & (ui < intr.width) & (vi >= 0) & (vi < intr.height) & (cam[:, 2] > 0.1)
        ui_c, vi_c = np.clip(ui, 0, intr.width - 1), np.clip(vi, 0, intr.height - 1)
        in_mask = ctx["mask_dilated"][vi_c, ui_c] & inside_image
        observed = ctx["depth"][vi_c, ui_c]
        with np.errstate(invalid="ignore"):
            # off the silhouette behind something nearer (a wall's edge, a table; not the floor
            # under a foot): hidden, not wrong
            hidden = np.isfinite(observed) & (observed < cam[:, 2] - st.occlusion_margin)
        if ctx.get("floor"):
            hidden &= front[:, 1] > st.occlusion_margin
        sel_sil = np.flatnonzero(inside_image & ~in_mask & ~hidden)
        with np.errstate(invalid="ignore"):
            sel_free = np.flatnonzero(in_mask & np.isfinite(observed) & (cam[:, 2] < observed - st.free_space_margin))
        n_samples = max(len(front), 1)
        s_sil = np.sqrt(st.data_weight / n_samples) / st.silhouette_std
        s_free = np.sqrt(st.data_weight / n_samples) / st.free_space_std
        if len(sel_sil):
            iy = ctx["nearest_rows"][vi_c[sel_sil], ui_c[sel_sil]]
            ix = ctx["nearest_cols"][vi_c[sel_sil], ui_c[sel_sil]]
            ax = (ix - intr.cx) / intr.fx
            ay = (iy - intr.cy) / intr.fy
            res = np.concatenate([cam[sel_sil, 0] - ax * cam[sel_sil, 2], cam[sel_sil, 1] - ay * cam[sel_sil, 2]])
            hw = np.sqrt(np.where(np.abs(res) < 0.05, 1.0, 0.05 / np.maximum(np.abs(res), 1e-9)))
            rows.append(res * s_sil * hw)
        if len(sel_free):
            res_free = cam[sel_free, 2] - observed[sel_free] + st.free_space_margin
            fw = np.sqrt(np.where(np.abs(res_free) < 0.05, 1.0, 0.05 / np.maximum(np.abs(res_free), 1e-9)))
            rows.append(res_free * s_free * fw)
        if with_jacobian and (len(sel_sil) or len(sel_free)):
            sel = samples[np.concatenate([sel_sil, sel_free])]
            dq = self._point_jacobian(
                verts[sel],
                bones[sel],
                sm.along[sel],
                across_rot[sel],
                positions,
                rotations,
                axes,
                pivots,
                lengths,
                calibrate,
            )
            if calibrate:
                dq[:, -1, :] = across_rot[sel]
            dcam = np.einsum("npi,ij->npj", dq, Rw)
            k = len(sel_sil)
            if k:
                jx = dcam[:k, :, 0] - ax[:, None] * dcam[:k, :, 2]
                jy = dcam[:k, :, 1] - ay[:, None] * dcam[:k, :, 2]
                jacs.append(np.concatenate([jx, jy]) * (s_sil * hw)[:, None])
            if len(sel_free):
                jacs.append(dcam[k:, :, 2] * (s_free * fw)[:, None])
        self._joint_rows(ctx, with_jacobian, positions, rotations, axes, pivots, lengths, calibrate, rows, jacs)
        return self._regularisers(x, ctx, with_jacobian, dofs, calibrate, rows, jacs)

    def _joint_rows(self, ctx, with_jacobian, positions, rotations, axes, pivots, lengths, calibrate, rows, jacs):
        """The observed-joint term: per confident observed joint, the model's bone end minus the
        observation (world frame), scaled by ``sqrt(confidence)`` and Huber-weighted; the weight
        of one joint is fixed (a frame with fewer joints weighs less)."""
        joints = ctx.get("joints")
        if joints is None:
            return
        st = self.settings
        bones, target, confidence = joints[:3]
        diff = positions[bones] - target
        dist = np.linalg.norm(diff, axis=1)
        huber = np.where(dist < st.joint_huber, 1.0, st.joint_huber / np.maximum(dist, 1e-9))
        scale = np.sqrt(huber * confidence * st.joint_weight / len(self._joint_bones)) / st.joint_std
        rows.append((diff * scale[:, None]).ravel())
        if with_jacobian:
            K = len(bones)
            dq = self._point_jacobian(
                positions[bones],
                bones,
                np.ones(K),
                np.zeros((K, 3)),
                positions,
                rotations,
                axes,
                pivots,
                lengths,
                calibrate,
            )
            jacs.append((np.swapaxes(dq, 1, 2) * scale[:, None, None]).reshape(-1, dq.shape[1]))

    def _regularisers(self, x, ctx, with_jacobian, dofs, calibrate, rows, jacs):
        st = self.settings
        A = len(self.active)
        # temporal, limits, rest pose, lengths
        P = len(x)
        eye = np.eye(P)
        prediction = ctx["prediction"]
        if prediction is not None:
            angle_std, root_std = (
                (st.joint_temporal_angle_std, st.joint_temporal_root_std)
                if ctx.get("joints") is not None
                else (st.temporal_angle_std, st.temporal_root_std)
            )
            std = np.where(self._is_angle, angle_std, root_std) * ctx["temporal_scale"]
            rows.append((x[:A] - prediction) / std)
            jacs.append(eye[:A] / std[:, None])
        angles = x[:A]
        excess = angles - np.clip(angles, self._low - st.limit_slack, self._high + st.limit_slack)
        rows.append(excess / st.limit_std)
        jacs.append(eye[:A] * ((excess != 0) / st.limit_std)[:, None])
        rest = self._rest_std  # the root's rotation is free; spine, neck and clavicles stay near rest
        rows.append(angles / rest)
        jacs.append(eye[:A] / rest[:, None])
        if calibrate:
            ref = ctx["scale_reference"]
            rows.append((x[A:] - ref) / st.length_std)
            jacs.append(eye[A:] / st.length_std)
            anchor = ctx.get("scale_anchor")
            if anchor is not None:  # a fixed reference: lengths do not drift frame by frame
                rows.append((x[A:-1] - anchor) / st.anchor_std)
                jacs.append(eye[A:-1] / st.anchor_std)
            mean = np.mean(x[A:-1])
            rows.append((x[A:-1] - mean) / (2 * st.length_std))
            jm = eye[A:-1] - np.r_[np.zeros(A), np.full(P - A - 1, 1.0 / (P - A - 1)), 0.0][None, :]
            jacs.append(jm / (2 * st.length_std))
        if self.pose_term is not None:
            res, jac = self.pose_term(dofs)
            rows.append(res)
            jacs.append(jac[:, self.active] if jac.shape[1] == self.template.n_dofs else jac)
            if calibrate:
                jacs[-1] = np.concatenate([jacs[-1], np.zeros((len(res), P - A))], axis=1)
        residual = np.concatenate(rows)
        if not with_jacobian:
            return residual, None
        jacobian = np.concatenate([j if j.shape[1] == P else np.pad(j, ((0, 0), (0, P - j.shape[1]))) for j in jacs])
        return residual, jacobian

    def _solve(self, x, ctx, iterations, free=None):
        """Levenberg-Marquardt over the parameters ``x``; ``free`` (bool per parameter) freezes
        the others. Each candidate is evaluated with its Jacobian (steps are rarely rejected)."""
        r, J = self._residuals(x, ctx)
        cost = float(r @ r)
        rms = ctx.get("last_rms")
        mu = 1e-3
        for _ in range(iterations):
            if free is not None:
                J = J * free[None, :]
            H = J.T @ J
            g = J.T @ r
            damping = np.diag(H) + 1e-6
            for _ in range(self.settings.lm_tries):
                step = np.linalg.solve(H + mu * np.diag(damping), -g)
                candidate = x + step
                r_new, J_new = self._residuals(candidate, ctx)
                cost_new = float(r_new @ r_new)
                if cost_new < cost:
                    break
                mu *= 10.0
            else:
                break
            x, r, J, cost, rms = candidate, r_new, J_new, cost_new, ctx.get("last_rms")
            mu = max(mu / 3.0, 1e-6)
            if np.max(np.abs(step)) < 2e-3:
                break
        ctx["last_rms"] = rms  # the data rms of x (a rejected candidate's is not)
        return x, cost

    # -------------------------------------------------------------- per frame

    def _context(self, seg: Segmentation, intrinsics, depth, with_joints: bool = False):
        st = self.settings
        points = seg.points
        count = st.joint_points if with_joints else st.points
        if len(points) > count:
            pick = self._rng.choice(len(points), count, replace=False)
            points = points[pick]
        T = seg.world_from_camera
        world = points @ T[:, :3].T + T[:, 3]
        mask = dilate(seg.mask, 2)
        nearest_rows, nearest_cols = nearest_set_pixel(mask)
        return {
            "points": world,
            "world_from_camera": T,
            "camera_world": T[:, 3].copy(),
            "intrinsics": intrinsics,
            "depth": depth,
            "mask_dilated": mask,
            "nearest_rows": nearest_rows,
            "nearest_cols": nearest_cols,
        }

    def _a_pose(self) -> np.ndarray:
        """Dofs of a relaxed stance: arms 70 degrees down from the CMU T-pose, the rest at zero."""
        from videomocap.rotations import axis_rotation
        from videomocap.skeleton import dofs_from_global_rotations

        s = self.template
        rotations = np.tile(np.eye(3), (s.n_joints, 1, 1))
        for side, sign in (("l", -1.0), ("r", 1.0)):
            down = axis_rotation("Z", sign * np.radians(70.0))
            for name in ("humerus", "radius", "wrist", "hand", "fingers", "thumb"):
                rotations[s.index(side + name)] = down
        dofs = dofs_from_global_rotations(s, rotations, s.root_position)
        keep = np.zeros(s.n_dofs, dtype=bool)
        keep[self.active] = True
        return np.where(keep, dofs, 0.0)

    def _initial_dofs(self, ctx, scale):
        s = self.template
        dofs = self._a_pose()
        points = ctx["points"]
        centre = np.median(points, axis=0)
        to_camera = ctx["camera_world"] - centre
        to_camera[1] = 0.0
        to_camera /= max(np.linalg.norm(to_camera), 1e-9)
        rest = s.rest_positions()
        hip_height = (rest[0, 1] - rest[:, 1].min()) * scale
        low = np.percentile(points[:, 1], 2)
        root = centre - 0.08 * to_camera
        root[1] = low + hip_height if ctx.get("floor") else centre[1]
        for axis, name in enumerate(("tx", "ty", "tz")):
            dofs[s.channels.index((0, name))] = root[axis] - s.root_position[axis]
        heading = np.arctan2(to_camera[0], to_camera[2])
        return dofs, heading

    def fit(self, seg: Segmentation, intrinsics, depth: np.ndarray, joints=None) -> FitResult:
        """Fit the frame whose person is ``seg`` (from ``PersonSegmenter.segment``) in ``depth
        (H, W)`` metres, seen with ``intrinsics``; returns the frame's ``FitResult``.

        ``joints``: the frame's observed joints (``depth_detection.DepthJoints``: ``positions
        (K, 3)`` metres, camera frame, ``confidence (K,)``, in the order of the fitter's
        ``joint_names``) or None. With enough confident joints a new (or lost) track starts by
        inverse kinematics to them; while tracking they are a robust term beside the surface
        terms, a limb whose left and right the detector swapped against the track is swapped
        back for the frame, and a track that disagrees with the detector for
        ``joint_reinit_frames`` frames in a row is started again from the detector.

        Without joints a new track starts from ``init_headings`` headings; the ``hypotheses`` best
        are tracked side by side for ``hypothesis_frames`` frames and the one with the lowest
        summed cost is kept (front/back and left/right confusions show over a few frames).
        """
        if joints is not None and self.joint_names is None:
            raise ValueError("fit(joints=...) needs a DepthFitter built with joint_names")
        if seg.depth is not None:  # a subsampled segmentation: fit on its image
            depth, intrinsics = seg.depth, seg.intrinsics
        settings = self.settings
        s = self.template
        if not seg.found or len(seg.points) < 100:
            st = self.state
            st.failures += 1
            if st.failures > settings.max_failures:
                st.dofs = None
                self._hypotheses = None
            dofs = st.dofs if st.dofs is not None else np.zeros(s.n_dofs)
            missed = FitResult(dofs.copy(), np.inf, np.inf, int(len(seg.points)), False)
            for hypothesis in self._hypotheses or ():
                hypothesis.trail.append(missed)
            return missed
        raw = self._observed_joints(joints, seg, intrinsics, depth)
        observed = self._mirrored(raw) if raw is not None and self.state.mirrored else raw
        ctx = self._context(seg, intrinsics, depth, with_joints=observed is not None)
        ctx["floor"] = seg.floor is not None
        st = self.state
        if st.scales is None:
            height = self._stature(ctx) if seg.floor is not None else None
            ratio = float(np.clip(height / self.capsules.stature, 0.85, 1.2)) if height else 1.0
            st.scales = np.full(len(self.group_names), ratio)
            st.anchor = st.scales.copy()
        if observed is not None and self.calibrating:
            self._measure_lengths(observed)
        can_start = observed is not None and len(observed[0]) >= settings.joint_init_min
        if can_start and (st.dofs is None or self._hypotheses):
            # the detector says which way the person faces: no heading search, no hypotheses
            if self._hypotheses:
                self._hypotheses = None
            self._prepare(ctx)
            x, cost, rms = self._start_from_joints(ctx, raw)
            st.disagreement = 0
            return self._update(ctx, x, rms)
        if st.dofs is None:
            self._prepare(ctx)
            candidates = self._initialise(ctx)[: max(1, settings.hypotheses)]
            states = []
            for x, cost, rms in candidates:
                self.state = _copy_state(st)
                result = self._update(ctx, x, rms)
                self.state.score = cost
                self.state.trail = [result]
                states.append((self.state, result))
            self._hypotheses = [h for h, _ in states] if len(states) > 1 else None
            self._hypothesis_frames = 1
            self.state = states[0][0]
            return states[0][1]
        if self._hypotheses:
            results = []
            for hypothesis in self._hypotheses:
                self.state = hypothesis
                if hypothesis.dofs is None:
                    hypothesis.score = np.inf
                    results.append(None)
                    hypothesis.trail.append(FitResult(np.zeros(s.n_dofs), np.inf, np.inf, 0, False))
                    continue
                self._prepare(ctx)
                x, cost, rms = self._track(ctx)
                hypothesis.score += cost
                results.append(self._update(ctx, x, rms))
                hypothesis.trail.append(results[-1])
            best = int(np.argmin([h.score for h in self._hypotheses]))
            self.state = self._hypotheses[best]
            self._hypothesis_frames += 1
            if self._hypothesis_frames >= settings.hypothesis_frames:
                self._hypotheses = None
                self._settled = self.state.trail
                self.state.trail = None
            if results[best] is None:
                return FitResult(np.zeros(s.n_dofs), np.inf, np.inf, int(len(ctx["points"])), False)
            return results[best]
        self._prepare(ctx)
        if observed is None:
            x, cost, rms = self._track(ctx)
            return self._update(ctx, x, rms)
        ctx["joints"], swapped = self._match_sides(observed, ctx)
        x, cost, rms = self._track(ctx)
        median, worst = self._joint_disagreement(x, ctx)
        disagree = swapped or median > settings.joint_reinit_distance or worst > settings.joint_reinit_worst
        st.disagreement = st.disagreement + 1 if disagree else 0
        if can_start and st.disagreement >= settings.joint_reinit_frames:
            x, cost, rms = self._start_from_joints(ctx, raw)  # the detector's own labels, or their mirror
            st.disagreement = 0
            st.reinitialised += 1
            st.dofs = None  # a new start: no velocity across it
        return self._update(ctx, x, rms)

    # -------------------------------------------------------------- observed joints

    def _observed_joints(self, joints, seg, intrinsics, depth):
        """``(bones (K,), world positions (K, 3), confidence (K,), slot (K,))`` of the usable
        confident joints of ``joints`` (None when there are none), ``slot`` their position in
        the joint term's list. A joint the depth image contradicts is dropped: one outside the
        image, or in the free space in front of the person's surface seen at its pixel by more
        than ``joint_gate_margin`` (a joint is inside the body). (Not one off the silhouette:
        feet at the removed floor and thin limbs fall off it while right.)"""
        if joints is None or not len(self._joint_use):
            return None
        positions = np.asarray(joints.positions, dtype=np.float64)
        confidence = np.asarray(joints.confidence, dtype=np.float64)
        if positions.shape != (len(self.joint_names), 3) or confidence.shape != (len(self.joint_names),):
            raise ValueError(
                f"joints: positions {positions.shape} and confidence {confidence.shape} do not match the "
                f"{len(self.joint_names)} joint_names"
            )
        positions, confidence = positions[self._joint_use], confidence[self._joint_use]
        good = np.isfinite(positions).all(axis=1) & (confidence >= self.settings.joint_min_confidence)
        margin = self.settings.joint_gate_margin
        if margin is not None and good.any():
            z = np.where(good, positions[:, 2], 1.0)
            u = np.rint(intrinsics.fx * positions[:, 0] / np.maximum(z, 1e-3) + intrinsics.cx)
            v = np.rint(intrinsics.fy * positions[:, 1] / np.maximum(z, 1e-3) + intrinsics.cy)
            inside = good & (z > 0.1) & (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
            ui = np.clip(np.nan_to_num(u), 0, intrinsics.width - 1).astype(int)
            vi = np.clip(np.nan_to_num(v), 0, intrinsics.height - 1).astype(int)
            seen = depth[vi, ui]
            with np.errstate(invalid="ignore"):
                # on the person only: a thin limb's joint may project just off it, onto the room
                in_free_space = seg.mask[vi, ui] & np.isfinite(seen) & (z < seen - margin)
            good &= inside & ~in_free_space
        if not good.any():
            return None
        T = seg.world_from_camera
        world = positions @ T[:, :3].T + T[:, 3]
        slot = np.flatnonzero(good)
        return self._joint_bones[slot], world[slot], np.clip(confidence[slot], 0.0, 1.0), slot

    def _measure_lengths(self, observed) -> None:
        """Take the frame's observed bone lengths into the length anchor: per length group with
        observed chains (``_length_chains``), the distance between a chain's confident ends
        over the template's length of it; the anchor is each group's median over the
        calibration frames once ``anchor_min`` frames measured it."""
        st = self.state
        if st.measured is None:
            st.measured = {}
        bones, world, confidence = observed[:3]
        at = {int(b): w for b, w, c in zip(bones, world, confidence, strict=True) if c >= 0.5}
        for group, chains in self._length_chains.items():
            ratios = [
                np.linalg.norm(at[end] - at[start]) / length
                for start, end, length in chains
                if start in at and end in at
            ]
            if ratios:
                st.measured.setdefault(group, []).append(float(np.mean(ratios)))
        if st.anchor is None:
            return
        for group, values in st.measured.items():
            if len(values) >= self.settings.anchor_min:
                st.anchor[group] = float(np.clip(np.median(values), 0.7, 1.4))

    def _model_joints(self, x, ctx) -> np.ndarray:
        dofs = ctx["base"].copy()
        dofs[self.active] = x[: len(self.active)]
        lengths = self.lengths(x[len(self.active) : -1]) if ctx["calibrate"] else ctx["lengths"]
        return self.kinematics.pose(dofs, lengths)[0]

    def _match_sides(self, observed, ctx):
        """The observation with each limb group's left and right exchanged where the exchanged
        labels agree clearly better with the track's prediction (a detector's side swap);
        returns it and whether any group was exchanged."""
        bones, world, confidence, slot = observed
        if not self._joint_swaps:
            return observed[:3], False
        predicted = self._model_joints(np.r_[ctx["prediction_x"], ctx["extra"]], ctx)
        full = np.full((len(self._joint_bones), 3), np.nan)
        full[slot] = world
        conf = np.zeros(len(self._joint_bones))
        conf[slot] = confidence
        model = predicted[self._joint_bones]
        swapped = False
        for perm in self._joint_swaps:
            group = np.flatnonzero(perm != np.arange(len(perm)))
            both = group[np.isfinite(full[group, 0]) & np.isfinite(full[perm[group], 0])]
            if len(both) < 2:
                continue
            cap = 0.5
            as_is = np.minimum(np.linalg.norm(full[both] - model[both], axis=1), cap).sum()
            exchanged = np.minimum(np.linalg.norm(full[perm[both]] - model[both], axis=1), cap).sum()
            if exchanged < 0.5 * as_is and as_is > 0.1 * len(both):
                full[both], conf[both] = full[perm[both]], conf[perm[both]]
                swapped = True
        keep = np.isfinite(full[:, 0])
        return (self._joint_bones[keep], full[keep], conf[keep]), swapped

    def _joint_disagreement(self, x, ctx) -> tuple[float, float]:
        """Median and largest distance (metres) between the fitted bone ends and the confident
        observed joints (confidence at least 0.5: a doubtful joint alone starts nothing)."""
        bones, world, confidence = ctx["joints"][:3]
        distance = np.linalg.norm(self._model_joints(x, ctx)[bones] - world, axis=1)
        sure = distance[confidence >= 0.5]
        return float(np.median(distance)), float(sure.max()) if len(sure) else 0.0

    def _mirrored(self, observed):
        """``observed`` with every left and right joint exchanged (the person facing the other way)."""
        bones, world, confidence, slot = observed
        mirrored = self._mirror_slot[slot]
        return self._joint_bones[mirrored], world, confidence, mirrored

    def _faces_camera(self, x, ctx) -> bool:
        """Does the pose ``x`` face the camera (its forward, left hip to right hip crossed with up,
        towards the camera, horizontally)?"""
        s = self.template
        p = self._model_joints(x, ctx)
        left = p[s.index("lhipjoint")] - p[s.index("rhipjoint")]
        forward = np.cross(left, [0.0, 1.0, 0.0])
        to_camera = ctx["camera_world"] - p[0]
        return bool(forward[0] * to_camera[0] + forward[2] * to_camera[2] > 0)

    def _start_from_joints(self, ctx, raw):
        """A start by IK (``_initialise_from_joints``) from the detector's labels and from their
        mirror: the one whose cost is lower by more than ``facing_margin`` (a knee or an elbow
        bent the wrong way, the surface behind), else the one facing the camera. Sets
        ``state.mirrored`` and ``ctx`` to the winner's; returns its ``(x, cost, rms)``."""
        tries = []
        for mirrored in (False, True):
            attempt = dict(ctx)
            attempt["joints"] = (self._mirrored(raw) if mirrored else raw)[:3]
            x, cost, rms = self._initialise_from_joints(attempt)
            tries.append((cost, mirrored, x, rms, attempt))
        (cost_a, *_), (cost_b, *_) = tries
        margin = self.settings.facing_margin
        if cost_b < (1.0 - margin) * cost_a:
            pick = tries[1]
        elif cost_a < (1.0 - margin) * cost_b:
            pick = tries[0]
        else:
            facing = [self._faces_camera(t[2], t[4]) for t in tries]
            pick = tries[1] if facing[1] and not facing[0] else tries[0]
        cost, mirrored, x, rms, attempt = pick
        ctx.update(attempt)
        self.state.mirrored = mirrored  # (each start already zeroed the velocity)
        return x, cost, rms

    def _initialise_from_joints(self, ctx):
        """A start by inverse kinematics to the observed joints: the relaxed stance turned to
        the hips' (else the shoulders') heading and moved onto the observed root, solved on the
        joints alone (torso first), then with every term. Returns ``(x, cost, rms)``."""
        settings = self.settings
        s = self.template
        bones, world = ctx["joints"][:2]
        at = {int(b): w for b, w in zip(bones, world, strict=True)}
        base = self._a_pose()
        rest = s.rest_positions()
        root = at.get(0)
        if root is None:
            hips = [at[s.index(n)] for n in ("lhipjoint", "rhipjoint") if s.index(n) in at]
            root = np.mean(hips, axis=0) if hips else np.median(ctx["points"], axis=0)
        heading = None
        for left, right in (("lhipjoint", "rhipjoint"), ("lfemur", "rfemur"), ("lclavicle", "rclavicle")):
            a, b = s.index(left), s.index(right)
            if a in at and b in at:
                seen, model = at[a] - at[b], rest[a] - rest[b]
                heading = np.arctan2(seen[0], seen[2]) - np.arctan2(model[0], model[2])
                break
        if heading is None:
            heading = self._initial_dofs(ctx, 1.0)[1]
        for axis, name in enumerate(("tx", "ty", "tz")):
            base[s.channels.index((0, name))] = root[axis] - s.root_position[axis]
        base[s.channels.index((0, "ry"))] = heading
        ctx["base"] = base
        ctx["prediction"] = None
        x = np.r_[base[self.active], ctx["extra"]]
        ctx["ik_only"] = True
        if settings.coarse_iterations:
            x, _ = self._solve(x, ctx, settings.coarse_iterations, free=self._coarse_free(len(x)))
        x, _ = self._solve(x, ctx, settings.joint_init_iterations)
        ctx["ik_only"] = False
        x, cost = self._solve(x, ctx, settings.init_iterations)
        self.state.velocity = np.zeros(len(self.active))
        return x, cost, ctx["last_rms"]

    def pop_settled(self) -> list[FitResult] | None:
        """Once competing start hypotheses are decided: the winner's results for the frames
        they competed over (oldest first; the last is the frame just fitted), else None. An
        offline caller replaces what it stored for those frames."""
        settled, self._settled = self._settled, None
        return settled

    def _prepare(self, ctx) -> None:
        st = self.state
        ctx["calibrate"] = self.calibrating
        ctx["scale_reference"] = np.r_[st.scales, st.girth]
        ctx["scale_anchor"] = st.anchor
        ctx["girth"] = self._girth()
        ctx["lengths"] = self.lengths()
        ctx["extra"] = np.r_[st.scales, st.girth] if ctx["calibrate"] else np.zeros(0)
        if st.dofs is not None:
            ctx["base"] = st.dofs.copy()
            ctx["prediction_x"] = st.dofs[self.active] + 0.5 * st.velocity

    def _initialise(self, ctx) -> list:
        """Solutions from every start heading, best first: ``[(x, biased cost, rms)]``."""
        settings = self.settings
        s = self.template
        st = self.state
        base, heading = self._initial_dofs(ctx, float(np.mean(st.scales)))
        ctx["base"] = base
        ctx["prediction"] = None
        ry = s.channels.index((0, "ry"))
        out = []
        for k in range(settings.init_headings):
            start = base.copy()
            start[ry] = heading + 2 * np.pi * k / settings.init_headings
            x = np.r_[start[self.active], ctx["extra"]]
            # coarse to fine: the root and spine first, then every joint
            if settings.coarse_iterations:
                x, _ = self._solve(x, ctx, settings.coarse_iterations, free=self._coarse_free(len(x)))
            x, cost = self._solve(x, ctx, settings.init_iterations)
            # front and back fit depth almost equally well: prefer facing the sensor (how
            # people start a Kinect take) unless another heading fits clearly better
            turn = 2 * np.pi * k / settings.init_headings
            cost *= 1.0 + settings.facing_preference * (1.0 - np.cos(turn)) / 2.0
            out.append((x, cost, ctx["last_rms"]))
        st.velocity = np.zeros(len(self.active))
        return sorted(out, key=lambda item: item[1])

    def _track(self, ctx):
        st = self.state
        ctx["base"] = st.dofs.copy()
        prediction = ctx["prediction_x"]
        ctx["prediction"] = prediction
        ctx["temporal_scale"] = 1.0
        x = np.r_[prediction, ctx["extra"]]
        if ctx.get("joints") is not None and self.settings.joint_ik_iterations:
            # the joints set the global configuration (a limb far from its joints swings there
            # unhindered by the surface terms' local minima), then every term refines it
            ctx["ik_only"], ctx["temporal_scale"] = True, self.settings.joint_ik_temporal_scale
            x, _ = self._solve(x, ctx, self.settings.joint_ik_iterations)
            ctx["ik_only"], ctx["temporal_scale"] = False, 1.0
        iterations = self.settings.joint_iterations if ctx.get("joints") is not None else self.settings.iterations
        x, cost = self._solve(x, ctx, iterations)
        return x, cost, ctx["last_rms"]

    def _update(self, ctx, x, rms) -> FitResult:
        """Take the solution ``x`` into the track's state; the frame's ``FitResult``."""
        st = self.state
        settings = self.settings
        A = len(self.active)
        calibrate = ctx["calibrate"]
        st.frame += 1
        dofs = ctx["base"].copy()
        dofs[self.active] = x[:A]
        fitted = rms < settings.max_rms
        if fitted:
            if st.dofs is not None and st.velocity is not None:
                st.velocity = dofs[self.active] - st.dofs[self.active]
            else:
                st.velocity = np.zeros(A)
            st.dofs = dofs
            st.failures = 0
            if calibrate:
                # a frame's solve may wander (bad joints, few points): lengths stay human
                st.scales, st.girth = np.clip(x[A:-1], 0.7, 1.4), float(np.clip(x[-1], 0.7, 1.5))
                if st.calibrated_frames >= settings.calibration_frames // 3:
                    st.scale_sum = (st.scale_sum if st.scale_sum is not None else 0.0) + st.scales
                    st.girth_sum += st.girth
                st.calibrated_frames += 1
                if st.calibrated_frames >= settings.calibration_frames:
                    n = st.calibrated_frames - settings.calibration_frames // 3
                    st.scale_sum = st.scale_sum / max(n, 1) * st.calibrated_frames
                    st.girth_sum = st.girth_sum / max(n, 1) * st.calibrated_frames
        else:
            st.failures += 1
            st.dofs = None if st.failures > settings.max_failures else dofs
            st.velocity = np.zeros(A)
        return FitResult(dofs, float(rms * rms), float(rms), int(len(ctx["points"])), bool(fitted))

    def _coarse_free(self, n: int) -> np.ndarray:
        torso = {self.template.index(name) for name in ("root", "lowerback", "upperback", "thorax")}
        free = np.zeros(n, dtype=bool)
        free[: len(self.active)] = [self.template.channels[c][0] in torso for c in self.active]
        return free

    def _stature(self, ctx) -> float | None:
        heights = ctx["points"][:, 1]
        top = float(np.percentile(heights, 99.5))
        return top if 1.2 < top < 2.2 else None

    def reset(self) -> None:
        """Forget the track (the next frame starts from scratch); keeps the lengths."""
        self.state.dofs = None
        self.state.velocity = None


def prior_pose_term(bound, weight: float = 1.0) -> PoseTerm:
    """A ``PoseTerm`` from the project's prior (``videomocap.prior.BoundPrior``): residuals
    ``sqrt(2 * weight * nll)`` of the pose Gaussian with their gradient-derived Jacobian
    (a rank-one Gauss-Newton model of the NLL)."""

    def term(dofs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nll, grad = bound.pose_nll(dofs[None], gradient=True)
        value = max(float(nll[0] - bound._const), 1e-9) * weight
        r = np.sqrt(2.0 * value)
        return np.array([r]), (weight * grad[0] / r)[None, :]

    return term


def with_settings(settings: DepthFitSettings, **changes) -> DepthFitSettings:
    """A copy of ``settings`` with ``changes``."""
    return replace(settings, **changes)
