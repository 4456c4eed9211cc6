"""The monocular fit: joint angles and root translation from 2D keypoints, frame by frame.

``MonocularFitter(body, intrinsics, fps, prior=bound_prior)``; ``fitter.fit(keypoints)`` with
``keypoints`` ``(K, 3)`` (x, y pixels, confidence; ``KEYPOINT_NAMES`` order) returns a
``FrameFit``: the skeleton's dofs in the *camera-aligned world* (the camera frame turned by
``CAMERA_FROM_WORLD``: x right, y up, z towards the camera; ``contacts.world_alignment`` later
levels it on the floor). Each frame starts from the last one (constant-velocity prediction);
the first frame, and any frame after a track loss, starts from a search over headings.

Per frame a damped Gauss-Newton minimises (all terms squared and summed)::

    sum_k  c_k rho(|project(landmark_k) - keypoint_k| / s)   confidence-weighted, Cauchy-robust
  + lambda_pose |z(dofs)|^2_var                               the prior's pose Gaussian (optional)
  + sum_k rho(|(landmark_k - pelvis) - lifted_k| / s_lift)    the lifting network's 3D (optional)
  + |x - x_predicted|^2 / sigma_t^2                           temporal (both modes)
  + |dofs - clip(dofs)|^2 / sigma_limit^2                     ASF joint limits
  + contact rows                                              a standing foot keeps still, on the floor

(``s``: ``pixel_std`` times the person's height, ``lift_pixel_std`` in frames with lifted landmarks;
keypoints far from the lifted pose's projection are dropped first: ``gated_keypoints``)

over a reduced parameter set (``parameter_map``): fingers, hands, toes and the forearm twist
are not observable from the 24 keypoints and stay at zero; the three spine bones and the two
neck bones share one rotation each. Landmarks are those of the performer's skinned body
(``body.Body``, DESIGN.md "Keypoints"), through ``kinematics.LandmarkKinematics``. Left/right
label swaps of a limb pair are undone against the prediction before the solve, and the robust
loss discounts what is left.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, field, replace

import numpy as np

from videomocap.body import KEYPOINT_NAMES, MIRROR_INDEX, Body
from videomocap.fitting.kinematics import LandmarkKinematics
from videomocap.rotations import cross
from videomocap.skeleton import Skeleton, clip_dofs

# world (x right, y up, z to the camera) -> camera (OpenCV: x right, y down, z forward)
CAMERA_FROM_WORLD = np.diag([1.0, -1.0, -1.0])

MAX_STEP = 0.4
UP_LEVER = 0.3
_K = 24  # the keypoints; rows _K, _K + 1 of the kinematics are the root and its up point
_NAME = {name: k for k, name in enumerate(KEYPOINT_NAMES)}
# Keypoint index permutation that exchanges every left and right label.
SWAP = MIRROR_INDEX
PAIRS = [(k, int(SWAP[k])) for k in range(len(KEYPOINT_NAMES)) if SWAP[k] > k]
FOOT_POINTS = tuple(_NAME[n] for n in ("left_heel", "left_big_toe", "right_heel", "right_big_toe"))
TORSO = tuple(_NAME[n] for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip"))


def torso_length(points: np.ndarray) -> np.ndarray:
    """The shoulders' midpoint to the hips' midpoint of landmarks ``(..., K, 3)``: ``(...)``."""
    points = np.asarray(points)
    return np.linalg.norm(points[..., list(TORSO[:2]), :].mean(-2) - points[..., list(TORSO[2:]), :].mean(-2), axis=-1)


# Tied groups: bones sharing one rotation (the total split evenly between them).
_TIED = (("lowerback", "upperback", "thorax"), ("lowerneck", "upperneck"))
_FREE = (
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


@dataclass(frozen=True)
class FitSettings:
    """The fitter's knobs. Chosen on ``scripts/bench_capture.py --split val`` (8 clips of train
    subjects 02/05/07/09, 60 frames each; never on the held-out test subjects): the hand-set
    weights were checked one at a time there and kept (pose_weight 0.1 / 0.3 / 1.0: PA-MPJPE
    44.9 / 44.4 / 50.6 mm; temporal_std 0.25, upright_std 1.0: within 0.1 mm); contact_speed
    0.4 -> 1.0 with foot_lock_sigma 2 lowered foot skating 0.69 -> 0.56 m/s and acceleration
    error 14.1 -> 13.5 mm at +0.2 mm PA-MPJPE.

    ``pixel_std`` keypoint noise as a fraction of the person's height in pixels; ``robust``
    the Cauchy scale in those units; ``min_confidence``, ``min_keypoints`` below which a
    keypoint is ignored / a frame is not fitted; ``pose_weight`` of the prior's pose term;
    ``temporal_std`` per frame at 30 fps (radians; ``translation_std`` metres); ``limit_std``
    radians; ``contact_std`` metres; ``iterations`` per tracked frame, ``search_iterations`` per
    heading hypothesis; ``search_per_frame`` (0: all at once) spreads the heading search over
    frames, that many hypotheses a frame (live: no frame pays for the whole search; the frames
    of the sweep are reported not fitted, and a lost track waits for the next sweep instead of
    searching at once); ``repair_swaps`` relabels left/right pairs against the prediction;
    ``restart_iterations`` of the second start, tried every ``restart_every`` tracked frames
    (``LIVE_SETTINGS``: fewer, for real time); ``flip_iterations`` per kinematic flip of each
    upper arm and thigh, tried every ``flip_every`` frames, half a period after the restarts
    (all four, or one in turn with ``flip_one_at_a_time``); ``rest_std``
    radians, a weak pull of the joint angles to the rest pose; ``contact_speed`` m/s below which
    a low foot point of the smoothed clip counts as standing (offline contacts and foot lock);
    ``foot_lock_sigma`` frames, a Gaussian smoothing of the foot lock's shifts (0: none);
    ``lost_error`` median robust error (in ``pixel_std``) that counts as lost; ``lift_std``
    metres, the weight of the lifting network's pelvis-relative landmarks (``fit(lifted=...)``),
    ``lift_robust`` the Cauchy scale of that term in ``lift_std`` units (chosen on val with the
    detector's keypoints and session 10's first lifter: lift_std 0.08 / 0.04 / 0.02 m gave
    PA-MPJPE 83.2 / 81.6 / 81.3 mm, 98.5 without the term; 0.04 keeps more weight on the
    keypoints, which matters when they are good). ``lift_pixel_std`` replaces ``pixel_std`` in
    the frames fitted with lifted landmarks: those carry the window's evidence, and the keypoint
    model's own 2D error (0.056 of the height on the val renders) is larger than ``pixel_std``
    (chosen on val with the detector's keypoints, session 11: 0.012 / 0.02 / 0.03 gave PA-MPJPE
    77.5 / 75.3 / 74.9 mm; ground truth + ``corrupt()`` 40.4 / 42.0 mm for 0.012 / 0.02).
    ``lift_gate`` (with lifted landmarks; 0: off; wider in ``LIVE_SETTINGS``): a keypoint further
    than this share of the person's height from the lifted pose's projection is not used
    (``gated_keypoints``): on
    the val renders the lifted pose's projection is nearer the truth than the detections (2D
    error 0.052 against 0.059 of the height), and what it flags is mostly a limb's keypoint
    found on the other limb (chosen on val, session 12: gates 0 / 0.12 / 0.1 / 0.08 / 0.06 / 0.05
    / 0.04 gave PA-MPJPE 72.7 / 72.8 / 72.3 / 71.8 / 71.4 / 71.8 / 71.5 mm).
    """

    pixel_std: float = 0.012
    robust: float = 3.0
    min_confidence: float = 0.2
    min_keypoints: int = 6
    pose_weight: float = 0.3
    temporal_std: float = 0.12
    translation_std: float = 0.06
    limit_std: float = np.radians(2.0)
    rest_std: float = 1.5
    upright_std: float = 0.4
    contact_std: float = 0.01
    contact_speed: float = 1.0
    foot_lock_sigma: float = 2.0
    iterations: int = 5
    search_iterations: int = 20
    search_headings: int = 8
    search_per_frame: int = 0
    restart_iterations: int = 8
    restart_every: int = 1
    flip_iterations: int = 6
    flip_every: int = 1
    flip_one_at_a_time: bool = False
    repair_swaps: bool = True
    lost_error: float = 4.0
    lift_std: float = 0.04
    lift_robust: float = 3.0
    lift_pixel_std: float = 0.02
    lift_gate: float = 0.06


# Live capture: fewer iterations, a restart every 10th frame and one limb's flip every 5th (never
# on the same frame), the heading search two hypotheses a frame: about 6 landmark evaluations
# per frame on average instead of ~70 offline, and at most ~30 on any frame. The causal lifter
# is less sure than the offline one (its landmarks' PA-MPJPE on the val renders 99.9 mm against
# 71.8), so its gate is wider (chosen on val, session 14: live PA-MPJPE 102.9 / 101.2 / 101.1 mm
# for gates 0.06 / 0.1 / 0 (off), MPJPE 155.9 / 153.3 / 155.6, 106.6 / 159.9 without the lifter).
LIVE_SETTINGS = FitSettings(
    iterations=3,
    restart_every=10,
    flip_every=5,
    flip_iterations=4,
    flip_one_at_a_time=True,
    search_iterations=12,
    search_per_frame=1,
    lift_gate=0.1,
)


def one_blas_thread():
    """Context manager: BLAS on one thread. The fitter's matrices are tiny (~250 x 50): with
    OpenBLAS's threads the per-frame CPU time doubled and, on a loaded machine, the wall time
    went up fourfold (spinning threads waiting for a busy core)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1, user_api="blas")


@dataclass
class FrameFit:
    """One frame's result: ``dofs`` ``(D,)`` (camera-aligned world), ``fitted`` (False: too few
    keypoints or lost; ``dofs`` then holds the prediction), ``error`` (median normalised
    reprojection error), ``swapped`` (pairs relabelled), ``reinitialised``, ``joint_confidence``
    ``(J,)`` for the denoiser, ``landmarks`` ``(K, 3)`` camera-frame metres."""

    dofs: np.ndarray
    fitted: bool
    error: float
    swapped: int = 0
    reinitialised: bool = False
    joint_confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def parameter_map(skeleton: Skeleton) -> np.ndarray:
    """``(D, n)`` matrix ``A``: dofs = ``A @ x`` for the fitted parameters ``x`` (see module)."""
    columns: list[dict[int, float]] = []
    for c, (j, _) in enumerate(skeleton.channels):
        if j == 0:
            columns.append({c: 1.0})
    for names in _TIED:
        present = [n for n in names if n in skeleton.names]
        for channel in ("rx", "ry", "rz"):
            members = [
                skeleton.channels.index((skeleton.index(n), channel))
                for n in present
                if (skeleton.index(n), channel) in skeleton.channels
            ]
            if members:
                columns.append({m: 1.0 / len(members) for m in members})
    for name in _FREE:
        if name not in skeleton.names:
            continue
        j = skeleton.index(name)
        for c, (joint, channel) in enumerate(skeleton.channels):
            if joint == j and channel[0] == "r":
                columns.append({c: 1.0})
    A = np.zeros((skeleton.n_dofs, len(columns)))
    for i, entries in enumerate(columns):
        for c, v in entries.items():
            A[c, i] = v
    return A


def person_height_px(keypoints: np.ndarray, min_confidence: float) -> float:
    """Vertical extent of the confident keypoints ``(K, 3)`` in pixels (at least 20)."""
    ok = keypoints[:, 2] >= min_confidence
    if ok.sum() < 2:
        return 100.0
    y = keypoints[ok, 1]
    x = keypoints[ok, 0]
    return float(max(20.0, y.max() - y.min(), 0.5 * (x.max() - x.min())))


def neutral_dofs(skeleton: Skeleton) -> np.ndarray:
    """Dofs ``(D,)`` of a person standing with the arms down (the search's start; CMU's rest
    pose holds the arms out sideways, which tends to end in the wrong depth for the arms)."""
    from videomocap.rotations import axis_rotation
    from videomocap.skeleton import dofs_from_global_rotations

    rotations = np.tile(np.eye(3), (skeleton.n_joints, 1, 1))
    for side, angle in (("l", -np.pi / 2), ("r", np.pi / 2)):
        if f"{side}humerus" not in skeleton.names:
            continue
        arm = skeleton.index(f"{side}humerus")
        down = axis_rotation("Z", np.float64(angle))
        for j in range(skeleton.n_joints):
            b = j
            while b >= 0 and b != arm:
                b = int(skeleton.parents[b])
            if b == arm:
                rotations[j] = down
    return clip_dofs(skeleton, dofs_from_global_rotations(skeleton, rotations, skeleton.root_position))


class MonocularFitter:
    """Stateful per-frame fitter (see the module docstring).

    ``intrinsics``: ``(fx, fy, cx, cy)`` pixels. ``prior``: a ``prior.BoundPrior`` on
    ``body.skeleton`` or None (no learned terms: ``--no-prior``). ``floor``: ``(normal (3,),
    offset)`` in the camera-aligned world (height = normal . p + offset) for the contact terms,
    or None (then contacts are off until ``set_floor``).
    """

    def __init__(
        self,
        body: Body,
        intrinsics: tuple[float, float, float, float],
        fps: float = 30.0,
        prior=None,
        settings: FitSettings | None = None,
    ):
        self.body = body
        self.skeleton = body.skeleton
        # two extra points after the keypoints: the root and 30 cm up its own axis (uprightness)
        self.kinematics = LandmarkKinematics(body, ((0, (0.0, 0.0, 0.0)), (0, (0.0, UP_LEVER, 0.0))))
        self.fx, self.fy, self.cx, self.cy = (float(v) for v in intrinsics)
        self.fps = float(fps)
        self.prior = prior
        self.settings = settings or FitSettings()
        self.A = parameter_map(self.skeleton)
        self.n_params = self.A.shape[1]
        self.root_columns = [c for c, (j, _) in enumerate(self.skeleton.channels) if j == 0]
        self.translation_columns = [c for c, (j, ch) in enumerate(self.skeleton.channels) if j == 0 and ch[0] == "t"]
        self.heading_column = self.skeleton.channels.index((0, "ry")) if (0, "ry") in self.skeleton.channels else None
        self._joint_params = np.flatnonzero(~np.any(self.A[self.root_columns] != 0, axis=0))
        limits = self.skeleton.limits
        self._limited = np.flatnonzero(np.isfinite(limits).any(axis=1))
        self._rest_rows = np.eye(self.n_params)[self._joint_params]  # d joint params / d params
        self._limited_rows = self.A[self._limited]  # d limited dofs / d params
        # temporal std per parameter, per frame at this rate
        scale = 30.0 / self.fps
        param_is_translation = np.array([np.any(self.A[self.translation_columns, i]) for i in range(self.n_params)])
        self._temporal_std = scale * np.where(
            param_is_translation, self.settings.translation_std, self.settings.temporal_std
        )
        rest = self.kinematics.evaluate(np.zeros(self.skeleton.n_dofs), jacobian=False)[0]
        self._torso_m = float(torso_length(rest))
        self._height_m = float(rest[_NAME["head_top"], 1] - rest[list(FOOT_POINTS), 1].min())
        self._joint_keypoints = self._observed_by()
        self._neutral = neutral_dofs(self.skeleton)
        self._pinv = np.linalg.pinv(self.A)  # dofs -> parameters (exact on A's range)
        self._neutral_params = self._pinv @ self._neutral
        self._root_params = np.flatnonzero(np.any(self.A[self.root_columns] != 0, axis=0))
        self._flip_bones = []  # (bone, its three parameters in channel order)
        for bone in ("lhumerus", "rhumerus", "lfemur", "rfemur"):
            if bone in self.skeleton.names:
                j = self.skeleton.index(bone)
                columns = [c for c, (jj, ch) in enumerate(self.skeleton.channels) if jj == j and ch[0] == "r"]
                if len(columns) == 3:
                    self._flip_bones.append((bone, [int(np.flatnonzero(self.A[c])[0]) for c in columns]))
        # the root's rotation is stepped in world-axis increments (exp(delta) R), not in its Euler
        # angles: facing sideways puts CMU's XYZ root at gimbal lock
        order = self.skeleton.root_rotation_order
        self._root_order = order
        self._root_rotation_params = [
            int(np.flatnonzero(self.A[self.skeleton.channels.index((0, "r" + a.lower()))])[0]) for a in order
        ]
        self.floor: tuple[np.ndarray, float] | None = None
        self.contacts: dict[int, np.ndarray] = {}  # keypoint -> anchor (3,), camera-aligned world
        self._lifted: np.ndarray | None = None  # this frame's lifted landmarks, camera-aligned world
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the track: the next frame starts with a heading search."""
        self._x: np.ndarray | None = None
        self._x_previous: np.ndarray | None = None
        self._frames_tracked = 0
        self._sweep: dict | None = None  # the heading search in progress (``search_per_frame``)
        self._previous_feet: dict[int, np.ndarray] = {}

    def set_floor(self, normal: np.ndarray, offset: float) -> None:
        self.floor = (np.asarray(normal, dtype=np.float64), float(offset))

    def _observed_by(self) -> list[np.ndarray]:
        """Per joint, the keypoints whose landmark moves with that joint's rotation (those held
        by the joint's own bone or a bone below it)."""
        skeleton = self.skeleton
        out = []
        for j in range(skeleton.n_joints):
            below = set()
            for bone, keypoint in zip(self.kinematics.bone, self.kinematics.keypoint, strict=True):
                b = int(bone)
                while b >= 0 and b != j:
                    b = int(skeleton.parents[b])
                if b == j and keypoint < _K:
                    below.add(int(keypoint))
            out.append(np.array(sorted(below), dtype=np.int64))
        return out

    # ------------------------------------------------------------------ one frame
    def fit(
        self, keypoints: np.ndarray, contacts: dict[int, np.ndarray] | None = None, lifted: np.ndarray | None = None
    ) -> FrameFit:
        """Fit one frame: ``keypoints`` ``(K, 3)`` pixels + confidence (NaN or 0 = missing).
        ``contacts``: keypoint index -> anchor ``(3,)`` (camera-aligned world metres) held this
        frame (None: the fitter's own causal contact tracking). ``lifted``: ``(K, 3)`` the
        landmarks relative to the pelvis in the camera frame (metres, scaled to this body), from
        ``lifting.Lifter``, or None (NaN rows are ignored): a term pulling the body towards them."""
        with self._lift_term(lifted):
            return self._fit(keypoints, contacts)

    def _sigma(self, kp: np.ndarray) -> float:
        """The reprojection term's noise in pixels for keypoints ``kp``: ``pixel_std`` (or
        ``lift_pixel_std`` in a frame with lifted landmarks) times the person's height."""
        s = self.settings
        return (s.pixel_std if self._lifted is None else s.lift_pixel_std) * person_height_px(kp, s.min_confidence)

    @contextlib.contextmanager
    def _lift_term(self, lifted: np.ndarray | None):
        """The lifted landmarks ``lifted`` (camera frame, or None) as this frame's lift term."""
        self._lifted = None
        if lifted is not None and np.isfinite(lifted).any():
            self._lifted = np.asarray(lifted, dtype=np.float64) @ CAMERA_FROM_WORLD  # camera -> world axes
        try:
            yield
        finally:
            self._lifted = None

    def _fit(self, keypoints: np.ndarray, contacts: dict[int, np.ndarray] | None) -> FrameFit:
        s = self.settings
        kp = np.nan_to_num(np.asarray(keypoints, dtype=np.float64), nan=0.0)
        kp[:, 2] = np.where(kp[:, 2] >= s.min_confidence, np.clip(kp[:, 2], 0.0, 1.0), 0.0)
        n_seen = int(np.count_nonzero(kp[:, 2]))
        sigma = self._sigma(kp)
        if n_seen < s.min_keypoints:
            dofs = self._predicted_dofs()
            self._advance(None)
            return FrameFit(dofs, False, float("inf"), joint_confidence=np.zeros(self.skeleton.n_joints))
        swapped = 0
        reinit = self._x is None
        if reinit and s.search_per_frame:
            found = self._search_step(kp, sigma)
            if found is None:  # the sweep goes on with the next frame
                return FrameFit(
                    np.full(self.skeleton.n_dofs, np.nan),
                    False,
                    float("inf"),
                    joint_confidence=np.zeros(self.skeleton.n_joints),
                )
            x, err = found
        elif reinit:
            x, err = self._search(kp, sigma)
        else:
            prediction = self._prediction()
            if s.repair_swaps:
                kp, swapped = self._unswap(kp, prediction, sigma)
            x, err = self._solve(prediction, kp, sigma, prediction, s.iterations, contacts, checked=False)
            self._frames_tracked += 1
            restart = bool(s.restart_iterations) and self._frames_tracked % s.restart_every == 0
            if restart:
                x, err = self._restart(x, err, kp, sigma, contacts)
            if s.flip_iterations and (self._frames_tracked + s.flip_every // 2) % s.flip_every == 0:
                x, err = self._try_flips(x, err, kp, sigma, contacts)
            if err > s.lost_error and s.search_per_frame:
                if not restart:  # live: the cheap second start first; still lost: the sweep
                    x, err = self._restart(x, err, kp, sigma, contacts)
            elif err > s.lost_error:
                x2, err2 = self._search(kp, sigma)
                if err2 < err:
                    x, err, reinit = x2, err2, True
        fitted = err <= s.lost_error
        dofs = self.A @ x
        if fitted:
            self._advance(x)
        else:
            self.reset()
        landmarks = self.kinematics.evaluate(dofs, jacobian=False)[0][:_K] @ CAMERA_FROM_WORLD.T
        if contacts is None and fitted:
            self._track_contacts(landmarks @ CAMERA_FROM_WORLD, kp, sigma)
        confidence = np.array([kp[idx, 2].mean() if len(idx) else 0.0 for idx in self._joint_keypoints])
        return FrameFit(dofs, bool(fitted), float(err), swapped, bool(reinit), confidence * fitted, landmarks)

    def refine(
        self, result: FrameFit, keypoints: np.ndarray, contacts: dict[int, np.ndarray], iterations: int = 3,
        lifted: np.ndarray | None = None,
    ) -> FrameFit:
        """``result`` re-solved with the contact rows of ``contacts`` (keypoint -> anchor) and a
        tether to itself: the offline pass that plants standing feet (no search, no flips).
        ``lifted``: the frame's lifted landmarks, as ``fit`` took them (the same term)."""
        if not result.fitted or not contacts:
            return result
        s = self.settings
        kp = np.nan_to_num(np.asarray(keypoints, dtype=np.float64), nan=0.0)
        kp[:, 2] = np.where(kp[:, 2] >= s.min_confidence, np.clip(kp[:, 2], 0.0, 1.0), 0.0)
        x0 = self._pinv @ result.dofs
        with self._lift_term(lifted):
            x, err = self._solve(x0, kp, self._sigma(kp), x0, iterations, contacts, checked=False)
        if err > s.lost_error:
            return result
        dofs = self.A @ x
        landmarks = self.kinematics.evaluate(dofs, jacobian=False)[0][:_K] @ CAMERA_FROM_WORLD.T
        return replace(result, dofs=dofs, error=float(err), landmarks=landmarks)

    def _restart(self, x: np.ndarray, err: float, kp: np.ndarray, sigma: float, contacts) -> tuple[np.ndarray, float]:
        """A second start from the neutral pose at the tracked root, kept when it explains the
        frame better under the prior: tracking alone drifts into depth-flipped limbs."""
        start = self._neutral_params.copy()
        start[self._root_params] = x[self._root_params]
        x2, err2 = self._solve(start, kp, sigma, None, self.settings.restart_iterations, contacts)
        if self._cost(x2, kp, sigma, contacts) < self._cost(x, kp, sigma, contacts):
            return x2, err2
        return x, err

    def _advance(self, x: np.ndarray | None) -> None:
        if x is None:
            if self._x is not None:  # coast: keep the last pose, drop the velocity
                self._x_previous = self._x
            return
        self._x_previous = self._x if self._x is not None else x
        self._x = x

    def _prediction(self) -> np.ndarray:
        assert self._x is not None
        previous = self._x_previous if self._x_previous is not None else self._x
        predicted = self._x + 0.5 * (self._x - previous)
        predicted[self._root_rotation_params] = self._x[self._root_rotation_params]
        return predicted

    def _predicted_dofs(self) -> np.ndarray:
        if self._x is None:
            return np.full(self.skeleton.n_dofs, np.nan)
        return self.A @ self._x

    # ------------------------------------------------------------------ contacts (causal)
    def _track_contacts(self, world_landmarks: np.ndarray, kp: np.ndarray, sigma: float) -> None:
        """Hold a foot point still while it stays low: anchors from this frame for the next.

        A point is planted when it is low and slow (``contact_speed`` since the last frame); it
        is released when it rises, or when its keypoint has moved more than 3 noise sigmas away
        from the anchor's projection (the held point itself cannot show the foot lifting: the
        contact rows keep it at the anchor)."""
        previous, self._previous_feet = self._previous_feet, {k: world_landmarks[k] for k in FOOT_POINTS}
        if self.floor is None:
            return
        normal, offset = self.floor
        step = self.settings.contact_speed / self.fps
        for k in FOOT_POINTS:
            p = world_landmarks[k]
            height = float(normal @ p + offset)
            anchor = self.contacts.get(k)
            if anchor is not None:
                seen = kp[k, 2] > 0
                moved = seen and np.linalg.norm(self._project(anchor[None])[0][0] - kp[k, :2]) > 3.0 * sigma
                if height >= 0.04 or moved:
                    self.contacts.pop(k, None)
            elif height < 0.04 and k in previous and np.linalg.norm(p - previous[k]) < step:
                self.contacts[k] = p - height * normal

    # ------------------------------------------------------------------ the search
    def _search(self, kp: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
        """Start over: heading hypotheses at the depth that the torso (or height) implies."""
        s = self.settings
        start = self._root_start(kp)
        best = (None, np.inf)
        for heading in np.linspace(0.0, 2 * np.pi, s.search_headings, endpoint=False):
            x, err = self._heading_hypothesis(kp, sigma, start, heading)
            if err < best[1]:
                best = (x, err)
        self.contacts = {}
        return best

    def _search_step(self, kp: np.ndarray, sigma: float) -> tuple[np.ndarray, float] | None:
        """One frame's share of the heading search: the best hypothesis so far re-solved on this
        frame (the person moves on), then ``search_per_frame`` new headings; the best once every
        heading was tried, else None."""
        s = self.settings
        if self._sweep is None:
            self._sweep = {"next": 0, "best": None}
        sweep = self._sweep
        if sweep["best"] is not None:
            sweep["best"] = self._solve(sweep["best"][0], kp, sigma, None, s.iterations, {})
        start = self._root_start(kp)
        end = min(sweep["next"] + s.search_per_frame, s.search_headings)
        for i in range(sweep["next"], end):
            x, err = self._heading_hypothesis(kp, sigma, start, 2 * np.pi * i / s.search_headings)
            if sweep["best"] is None or err < sweep["best"][1]:
                sweep["best"] = (x, err)
        sweep["next"] = end
        if end < s.search_headings:
            return None
        self._sweep = None
        self.contacts = {}
        return sweep["best"]

    def _heading_hypothesis(
        self, kp: np.ndarray, sigma: float, start: np.ndarray, heading: float
    ) -> tuple[np.ndarray, float]:
        """The neutral pose at ``start`` facing ``heading``, solved onto the keypoints."""
        s = self.settings
        dofs = self._neutral.copy()
        dofs[self.translation_columns] = start - self.skeleton.root_position
        if self.heading_column is not None:
            dofs[self.heading_column] = heading
        x0 = self._pinv @ dofs
        # plain least squares first (every keypoint is an outlier at the start), then robust
        x, _ = self._solve(x0, kp, sigma, None, s.search_iterations // 2, {}, robust=1e6)
        return self._solve(x, kp, sigma, None, s.search_iterations - s.search_iterations // 2, {})

    def _root_start(self, kp: np.ndarray) -> np.ndarray:
        """Root position (camera-aligned world) from the torso's (or the body's) pixel size."""
        ok = kp[:, 2] > 0
        torso = [k for k in TORSO if ok[k]]
        if all(ok[list(TORSO)]):
            size_px = np.linalg.norm(kp[list(TORSO[:2]), :2].mean(0) - kp[list(TORSO[2:]), :2].mean(0))
            depth = self.fx * self._torso_m / max(size_px, 1.0)
        else:
            depth = self.fy * self._height_m / person_height_px(kp, 1e-9)
        centre = kp[torso, :2].mean(0) if torso else kp[ok, :2].mean(0)
        camera = np.array([(centre[0] - self.cx) / self.fx * depth, (centre[1] - self.cy) / self.fy * depth, depth])
        return CAMERA_FROM_WORLD.T @ camera

    # ------------------------------------------------------------------ swaps
    def _unswap(self, kp: np.ndarray, x: np.ndarray, sigma: float) -> tuple[np.ndarray, int]:
        """Relabel left/right pairs whose swapped labels fit the prediction much better."""
        predicted = self._project(self.kinematics.evaluate(self.A @ x, jacobian=False)[0][:_K])[0]
        out = kp.copy()
        swaps = 0
        for a, b in PAIRS:
            if kp[a, 2] <= 0 or kp[b, 2] <= 0:
                continue
            same = np.sum((kp[a, :2] - predicted[a]) ** 2) + np.sum((kp[b, :2] - predicted[b]) ** 2)
            cross = np.sum((kp[a, :2] - predicted[b]) ** 2) + np.sum((kp[b, :2] - predicted[a]) ** 2)
            if cross < 0.5 * same and same - cross > (3 * sigma) ** 2:
                out[a], out[b] = kp[b], kp[a]
                swaps += 1
        return out, swaps

    # ------------------------------------------------------------------ the solve
    def _project(self, world: np.ndarray, jac: np.ndarray | None = None):
        """Pixels ``(K, 2)`` of camera-aligned world points ``(K, 3)`` (and d pixels / d dofs)."""
        p = world @ CAMERA_FROM_WORLD.T
        z = np.maximum(p[:, 2], 1e-3)
        uv = np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)
        if jac is None:
            return uv, None
        jc = np.einsum("ab,kbd->kad", CAMERA_FROM_WORLD, jac)
        du = (self.fx / z)[:, None] * jc[:, 0] - (self.fx * p[:, 0] / z**2)[:, None] * jc[:, 2]
        dv = (self.fy / z)[:, None] * jc[:, 1] - (self.fy * p[:, 1] / z**2)[:, None] * jc[:, 2]
        return uv, np.stack([du, dv], axis=1)

    def _solve(
        self,
        x0: np.ndarray,
        kp: np.ndarray,
        sigma: float,
        prediction: np.ndarray | None,
        iterations: int,
        contacts: dict[int, np.ndarray] | None,
        robust: float | None = None,
        checked: bool = True,
    ) -> tuple[np.ndarray, float]:
        """Damped Gauss-Newton from ``x0``; returns ``(x, median robust error)``.

        ``checked`` (the search): Levenberg-Marquardt, a step is kept only if it lowers the cost
        and the prior is re-linearised at every step. Unchecked (tracking, small moves): the
        prior is linearised once at ``x0`` and every (trust-region-clipped) step is taken.
        """
        s = self.settings
        robust = s.robust if robust is None else robust
        x = x0.copy()
        weights = kp[:, 2]
        contacts = self.contacts if contacts is None else contacts
        linear_prior = None
        if not checked and self.prior is not None and s.pose_weight > 0:
            r0, j0 = self._prior_rows(self.A @ x0, True)
            j0 = j0 @ self.A
            j0[:, self._root_rotation_params] = 0.0
            linear_prior = (r0, j0, x0)
        damping = 1e-3 if checked else 1e-4
        robust_error = float("inf")
        for _ in range(iterations):
            residual, jacobian, robust_error = self._residuals(
                x, kp, weights, sigma, prediction, contacts, robust, linear_prior=linear_prior
            )
            c = float(residual @ residual)
            H = jacobian.T @ jacobian
            g = jacobian.T @ residual
            step = np.linalg.solve(H + damping * (np.diag(np.diag(H)) + 1e-6 * np.eye(self.n_params)), -g)
            # trust region: no angle moves more than MAX_STEP radians, the root not MAX_STEP metres
            largest = float(np.abs(step).max())
            if largest > MAX_STEP:
                step *= MAX_STEP / largest
            if not checked:
                x = self._step(x, step)
                continue
            x_new = self._step(x, step)
            r_new = self._residuals(x_new, kp, weights, sigma, prediction, contacts, robust, jacobian=False)[0]
            c_new = float(r_new @ r_new)
            if c_new <= c:
                x, damping = x_new, max(damping * 0.3, 1e-7)
            else:
                damping *= 10.0
            if abs(c - c_new) < 1e-6 * max(c, 1.0):
                break
        err = self._reprojection_error(x, kp, sigma)
        return x, err

    def _try_flips(self, x: np.ndarray, err: float, kp: np.ndarray, sigma: float, contacts) -> tuple[np.ndarray, float]:
        """Kinematic flips (Sminchisescu & Triggs): each upper arm and thigh mirrored in depth
        about the plane through its joint facing the camera (the same image, the other 3D),
        refined, and kept when the frame's objective (reprojection + prior) prefers it."""
        from videomocap.skeleton import fk

        best, best_err, best_cost = x, err, self._cost(x, kp, sigma, contacts)
        bones = self._flip_bones
        if self.settings.flip_one_at_a_time:  # live: one limb per try, in turn (no frame pays for all)
            turn_index = (self._frames_tracked // max(self.settings.flip_every, 1)) % len(bones)
            bones = bones[turn_index : turn_index + 1]
        for bone, params in bones:
            dofs = self.A @ x
            positions, rotations = fk(self.skeleton, dofs)
            j = self.skeleton.index(bone)
            parent = int(self.skeleton.parents[j])
            start = positions[parent]
            d = positions[j] - start
            d /= max(np.linalg.norm(d), 1e-9)
            ray = CAMERA_FROM_WORLD.T @ np.array([0.0, 0.0, 1.0])  # world direction of the optical axis
            toward = start / max(np.linalg.norm(start), 1e-9)
            view = toward if np.isfinite(toward).all() else ray
            mirrored = d - 2.0 * (d @ view) * view
            axis = np.cross(d, mirrored)
            if np.linalg.norm(axis) < 1e-3:
                continue
            from videomocap.rotations import axis_angle_to_matrix, matrix_to_euler

            angle = np.arccos(np.clip(d @ mirrored, -1.0, 1.0))
            turn = axis_angle_to_matrix(axis / np.linalg.norm(axis) * angle)
            local = rotations[parent].T @ turn @ rotations[j]
            c = self.skeleton.axes[j]
            order = "".join(ch[1] for jj, ch in self.skeleton.channels if jj == j).upper()
            candidate = x.copy()
            candidate[params] = matrix_to_euler(c.T @ local @ c, order)
            refined, refined_err = self._solve(candidate, kp, sigma, None, self.settings.flip_iterations, contacts)
            cost = self._cost(refined, kp, sigma, contacts)
            if cost < best_cost:
                best, best_err, best_cost = refined, refined_err, cost
        return best, best_err

    def _root_matrix(self, x: np.ndarray) -> np.ndarray:
        """The root's world rotation ``R_0 = C_0 M_0 C_0^T`` for parameters ``x``."""
        from videomocap.rotations import euler_to_matrix

        c = self.skeleton.axes[0]
        return c @ euler_to_matrix(x[self._root_rotation_params], self._root_order) @ c.T

    def _with_root_matrix(self, x: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        from videomocap.rotations import matrix_to_euler

        c = self.skeleton.axes[0]
        out = x.copy()
        out[self._root_rotation_params] = matrix_to_euler(c.T @ rotation @ c, self._root_order)
        return out

    def _step(self, x: np.ndarray, step: np.ndarray) -> np.ndarray:
        """``x`` moved by ``step``: plain addition, except the root rotation: ``exp(delta) R``."""
        from videomocap.rotations import axis_angle_to_matrix

        delta = step[self._root_rotation_params]
        out = x + step
        out[self._root_rotation_params] = x[self._root_rotation_params]
        return self._with_root_matrix(out, axis_angle_to_matrix(delta) @ self._root_matrix(x))

    def _cost(self, x: np.ndarray, kp: np.ndarray, sigma: float, contacts) -> float:
        """The frame's objective without the temporal term (to compare two solutions)."""
        r = self._residuals(
            x,
            kp,
            kp[:, 2],
            sigma,
            None,
            self.contacts if contacts is None else contacts,
            self.settings.robust,
            jacobian=False,
        )[0]
        return float(r @ r)

    def _reprojection_error(self, x: np.ndarray, kp: np.ndarray, sigma: float) -> float:
        """Median reprojection error of the seen keypoints, in units of the noise scale."""
        uv = self._project(self.kinematics.evaluate(self.A @ x, jacobian=False)[0][:_K])[0]
        seen = kp[:, 2] > 0
        if not seen.any():
            return float("inf")
        return float(np.median(np.linalg.norm(uv[seen] - kp[seen, :2], axis=1)) / sigma)

    def _residuals(
        self, x, kp, weights, sigma, prediction, contacts, robust_scale, jacobian: bool = True, linear_prior=None
    ):
        s = self.settings
        dofs = self.A @ x
        world, jac = self.kinematics.evaluate(dofs, jacobian=jacobian)
        if jacobian:
            jac = jac @ self.A  # (K + 2, 3, n) w.r.t. the parameters
            lever = world - world[_K]
            for axis, column in enumerate(self._root_rotation_params):
                jac[:, :, column] = cross(np.eye(3)[axis], lever)
        uv, duv = self._project(world[:_K], None if jac is None else jac[:_K])
        seen = weights > 0
        e = (uv - kp[:, :2]) / sigma  # (K, 2) in noise units
        norm = np.linalg.norm(e, axis=1)
        # Cauchy IRLS: residual scaled so its square is the Cauchy cost's quadratic majoriser
        robust = 1.0 / np.sqrt(1.0 + (norm / robust_scale) ** 2)
        w = np.sqrt(weights) * robust
        rows = [(e * w[:, None])[seen].ravel()]
        jrows = [((duv / sigma) * w[:, None, None])[seen].reshape(-1, self.n_params)] if jacobian else []
        robust_error = None  # the median error is computed once per solve (_reprojection_error)
        if linear_prior is not None:
            r0, j0, x0 = linear_prior
            rows.append(r0 + j0 @ (x - x0))
            jrows.append(j0)
        elif self.prior is not None and s.pose_weight > 0:
            r, jr = self._prior_rows(dofs, jacobian)
            rows.append(r)
            if jacobian:
                jr = jr @ self.A
                jr[:, self._root_rotation_params] = 0.0  # the pose prior leaves the root's rotation free
                jrows.append(jr)
        if prediction is not None:
            from videomocap.rotations import matrix_to_axis_angle

            difference = x - prediction
            turn = self._root_matrix(x) @ self._root_matrix(prediction).T
            difference[self._root_rotation_params] = matrix_to_axis_angle(turn)
            rows.append(difference / self._temporal_std)
            if jacobian:
                jrows.append(np.diag(1.0 / self._temporal_std))
        # people stand upright more often than not: a weak pull of the torso axis (pelvis to
        # neck) towards the vertical resolves the lean/bend ambiguity of one view
        for top, bottom, length in ((_NAME["neck"], _NAME["pelvis"], self._torso_m), (_K + 1, _K, UP_LEVER)):
            axis = world[top] - world[bottom]
            rows.append(axis[[0, 2]] / (length * s.upright_std))
            if jacobian:
                jrows.append((jac[top] - jac[bottom])[[0, 2]] / (length * s.upright_std))
        if self._lifted is not None:  # the lifting network's pelvis-relative landmarks
            pelvis = _NAME["pelvis"]
            use = np.flatnonzero(np.isfinite(self._lifted).all(axis=1))
            use = use[use != pelvis]
            d = (world[use] - world[pelvis]) - self._lifted[use]
            dn = np.linalg.norm(d, axis=1) / s.lift_std
            wl = 1.0 / np.sqrt(1.0 + (dn / s.lift_robust) ** 2)
            rows.append((d * (wl / s.lift_std)[:, None]).ravel())
            if jacobian:
                jl = (jac[use] - jac[pelvis][None]) * (wl / s.lift_std)[:, None, None]
                jrows.append(jl.reshape(-1, self.n_params))
        # a weak pull of the joint angles towards the rest pose keeps unobserved angles finite
        rows.append(x[self._joint_params] / s.rest_std)
        if jacobian:
            jrows.append(self._rest_rows / s.rest_std)
        values = dofs[self._limited]
        low, high = self.skeleton.limits[self._limited].T
        excess = values - np.clip(values, low, high)
        rows.append(excess / s.limit_std)
        if jacobian:
            jrows.append(((excess != 0) / s.limit_std)[:, None] * self._limited_rows)
        if self.floor is not None:
            normal, offset = self.floor
            for k in FOOT_POINTS:
                anchor = contacts.get(k) if contacts else None
                height = float(normal @ world[k] + offset)
                if anchor is not None:
                    rows.append((world[k] - anchor) / s.contact_std)
                    if jacobian:
                        jrows.append(jac[k] / s.contact_std)
                elif height < 0.0:  # never below the floor
                    rows.append(np.array([height / s.contact_std]))
                    if jacobian:
                        jrows.append((normal @ jac[k])[None] / s.contact_std)
        residual = np.concatenate(rows)
        if not jacobian:
            return residual, None, robust_error
        return residual, np.vstack(jrows), robust_error

    def _prior_rows(self, dofs: np.ndarray, jacobian: bool):
        """The pose prior as residuals ``sqrt(w) z / sqrt(var)`` and their Jacobian (P, D)."""
        bound = self.prior
        scale = np.sqrt(self.settings.pose_weight / bound.prior.var)
        if not jacobian:
            feats = bound.features.features(dofs)
            z = (feats[bound.pose] - bound.prior.mean) @ bound.prior.basis
            return z * scale, None
        feats, blocks = bound.features.features_and_jacobian(dofs)
        z = (feats[bound.pose] - bound.prior.mean) @ bound.prior.basis
        if not hasattr(self, "_prior_selector"):
            selector = np.zeros((bound.prior.n_pose, bound.features.n_features))
            selector[:, bound.pose] = bound.prior.basis.T
            self._prior_selector = selector
        jz = bound.features.pullback(self._prior_selector, blocks)  # (P, D)
        return z * scale, jz * scale[:, None]


def with_settings(fitter: MonocularFitter, **changes) -> MonocularFitter:
    """A fresh fitter like ``fitter`` with some settings changed (for benchmarks)."""
    return MonocularFitter(
        fitter.body,
        (fitter.fx, fitter.fy, fitter.cx, fitter.cy),
        fitter.fps,
        fitter.prior,
        replace(fitter.settings, **changes),
    )


# ---------------------------------------------------------------------------------- whole clips


@dataclass
class ClipFit:
    """A fitted clip. ``skeleton`` the performer's; ``dofs`` ``(T, D)`` in CMU's world (Y up,
    floor y = 0); ``camera_dofs`` ``(T, D)`` in the camera-aligned world (camera-frame joints
    are ``CAMERA_FROM_WORLD @ fk(camera_dofs)``); ``fitted`` ``(T,)``; ``reinitialised``
    ``(T,)``; ``floor`` in the camera-aligned world; ``level`` the rotation between them."""

    skeleton: Skeleton
    dofs: np.ndarray
    camera_dofs: np.ndarray
    fitted: np.ndarray
    reinitialised: np.ndarray
    floor: tuple[np.ndarray, float]
    level: np.ndarray

    def camera_positions(self) -> np.ndarray:
        """``(T, J, 3)`` joint positions (ASF bone ends, root) in the camera frame, metres."""
        from videomocap.skeleton import forward_kinematics

        return forward_kinematics(self.skeleton, self.camera_dofs) @ CAMERA_FROM_WORLD.T


def run_fitter(
    fitter: MonocularFitter,
    keypoints: np.ndarray,
    anchors: list[dict] | None = None,
    progress=None,
    lifted: np.ndarray | None = None,
) -> list[FrameFit]:
    """``fitter.fit`` over ``keypoints`` ``(T, K, 3)``; ``anchors`` per frame (or causal contacts);
    ``lifted`` ``(T, K, 3)`` the lifting network's landmarks (``fit(lifted=)``) or None."""
    results = []
    for t in range(len(keypoints)):
        results.append(
            fitter.fit(keypoints[t], None if anchors is None else anchors[t], None if lifted is None else lifted[t])
        )
        if progress is not None:
            progress(1)
    return results


def _on_one_blas_thread(function):
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return function(*args, **kwargs)

    return wrapper


@_on_one_blas_thread
def fit_clip(
    keypoints: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    fps: float,
    *,
    skeleton: Skeleton | None = None,
    height_m: float = 1.70,
    prior=None,
    use_prior: bool = True,
    estimate_bones: bool = False,
    contacts: bool = True,
    foot_lock: bool = True,
    smooth: bool = True,
    settings: FitSettings | None = None,
    progress=None,
    lift: bool = True,
    lifter=None,
) -> ClipFit:
    """Offline fit of a whole clip of keypoints ``(T, K, 3)`` (pixels + confidence).

    1. per-frame fit on ``skeleton`` (default: the CMU template at ``height_m``);
    2. (``estimate_bones``) the performer's proportions from the clip (``bones.estimate_lengths``),
       then refit; off by default: on held-out renders it raised PA-MPJPE (33.7 -> 56.8 mm on
       03_01), the template scaled to ``height_m`` fits better;
    3. (``use_prior`` and ``smooth``) the prior's offline denoiser over the clip;
    4. (``contacts``) the floor and the standing feet from that smoothed motion, each frame
       refined with its feet anchored (``MonocularFitter.refine``), then smoothed again;
    5. (``contacts`` and ``foot_lock``) the root shifted so that standing feet do not slide
       (``contacts.foot_lock_offsets``: the smoothing lets them drift again).

    ``prior``: a ``MotionPrior`` (default: the shipped one when ``use_prior``). ``progress``:
    called with a frame count as frames are fitted (three passes at most). ``lift``: the
    lifting network's landmarks as a term of every frame's fit (``lifter``, default the shipped
    ``models/lifter.onnx`` when it exists; ``lifted_landmarks``).
    """
    from videomocap.fitting import bones
    from videomocap.fitting import contacts as contact_model

    if skeleton is None:
        skeleton = bones.template_skeleton(height_m)
    if use_prior and prior is None:
        from videomocap.prior import load_default

        prior = load_default()
    keypoints = np.asarray(keypoints, dtype=np.float64)

    def fitter_for(skel: Skeleton) -> MonocularFitter:
        bound = prior.bind(skel) if use_prior else None
        return MonocularFitter(Body.from_skeleton(skel), intrinsics, fps, bound, settings)

    fitter = fitter_for(skeleton)
    raw_lift = lift_clip(keypoints, intrinsics, lifter) if lift else None
    lifted = scaled_to_body(fitter, raw_lift)
    observed = gated(fitter, keypoints, lifted, intrinsics)
    results = run_fitter(fitter, observed, progress=progress, lifted=lifted)
    if estimate_bones:
        depth = np.array([r.landmarks[_NAME["pelvis"], 2] if r.fitted else np.nan for r in results])
        skeleton = bones.estimate_lengths(skeleton, keypoints, depth, intrinsics[0], height_m)
        fitter = fitter_for(skeleton)
        lifted = scaled_to_body(fitter, raw_lift)  # the same lift, rescaled to the new body
        observed = gated(fitter, keypoints, lifted, intrinsics)
        results = run_fitter(fitter, observed, progress=progress, lifted=lifted)

    def smoothed(results: list[FrameFit]) -> np.ndarray:
        """The clip's dofs ``(T, D)``: the prior's denoiser over it, or gaps filled without it."""
        fitted = np.array([r.fitted for r in results])
        dofs = np.array([r.dofs for r in results])
        if not fitted.any():
            return dofs
        if use_prior and smooth:
            from videomocap.prior import denoise_dofs

            confidence = np.array([r.joint_confidence for r in results])
            return denoise_dofs(prior.bind(skeleton), np.where(fitted[:, None], dofs, np.nan), fps, confidence)
        return _fill_gaps(dofs, fitted) if not fitted.all() else dofs

    camera_dofs = smoothed(results)
    # the floor and the standing feet from the smoothed motion (per-frame fits jitter by
    # metres per second, which hides every contact); a moving average without the prior
    feet = np.array([fitter.kinematics.evaluate(d, jacobian=False)[0][list(FOOT_POINTS)] for d in camera_dofs])
    if not (use_prior and smooth) and len(feet) >= 5:
        from scipy.ndimage import uniform_filter1d

        feet = uniform_filter1d(feet, size=5, axis=0, mode="nearest")
    feet[~np.array([r.fitted for r in results])] = np.nan
    floor = contact_model.estimate_floor(feet)
    if contacts and np.isfinite(feet).any():
        standing = contact_model.detect_contacts(feet, floor, fps, fitter.settings.contact_speed)
        anchors = contact_model.contact_anchors(feet, standing, floor, FOOT_POINTS)
        fitter.set_floor(*floor)
        results = [fitter.refine(r, observed[t], anchors[t], lifted=None if lifted is None else lifted[t])
                   for t, r in enumerate(results)]
        camera_dofs = smoothed(results)
        if foot_lock:
            camera_dofs = _lock_feet(fitter, camera_dofs, floor, fps)
    if progress is not None:
        progress(len(results))
    fitted = np.array([r.fitted for r in results])
    world, level = contact_model.level_dofs(skeleton, camera_dofs, floor)
    return ClipFit(skeleton, world, camera_dofs, fitted, np.array([r.reinitialised for r in results]), floor, level)


def lifted_landmarks(fitter: MonocularFitter, keypoints: np.ndarray, intrinsics, lifter=None) -> np.ndarray | None:
    """The lifting network's pelvis-relative camera-frame landmarks ``(T, K, 3)`` for the clip,
    scaled to ``fitter``'s body (``scaled_to_body``), NaN where a frame could not be lifted;
    None when no lifting model is shipped."""
    return scaled_to_body(fitter, lift_clip(keypoints, intrinsics, lifter))


def lift_clip(keypoints: np.ndarray, intrinsics, lifter=None) -> tuple[np.ndarray, np.ndarray] | None:
    """``lifter.lift`` (default: the shipped model) of the clip's keypoints: ``(T, K, 3)``
    landmarks and ``(T,)`` lifted frames; None without a model or without a liftable frame."""
    from videomocap.fitting import lifting

    if lifter is None:
        if not lifting.MODEL_PATH.exists():
            return None
        lifter = lifting.shipped()
    points, ok = lifter.lift(keypoints, intrinsics)
    return (points, ok) if ok.any() else None


def scaled_to_body(fitter: MonocularFitter, lift: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
    """``lift_clip``'s landmarks scaled to ``fitter``'s body: the median torso length over the
    clip matched to the body's (None stays None)."""
    if lift is None:
        return None
    points, ok = lift
    torso = torso_length(points[ok])
    return points * (fitter._torso_m / max(float(np.median(torso)), 1e-3))


def placed_projection(lifted: np.ndarray, keypoints: np.ndarray, intrinsics, min_confidence: float = 0.2,
                      iterations: int = 10) -> np.ndarray:
    """The pelvis-relative lifted landmarks ``(T, K, 3)`` (camera frame, metres) placed in front of
    the camera and projected: ``(T, K, 2)`` pixels, NaN in frames without lifted landmarks or
    confident keypoints. Each frame's translation is the Cauchy-robust least-squares fit of the
    projection to the confident keypoints ``(T, K, 3)`` (Gauss-Newton from the depth at which
    the two spreads match, the residuals in units of 5 % of the person's height)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    lifted = np.asarray(lifted, dtype=np.float64)
    kp = np.nan_to_num(np.asarray(keypoints, dtype=np.float64), nan=0.0)
    w0 = ((kp[..., 2] >= min_confidence) & np.isfinite(lifted).all(-1)).astype(np.float64)  # (T, K)
    usable = w0.sum(1) >= 3
    X = np.nan_to_num(lifted)
    scale = np.array([0.05 * person_height_px(k, min_confidence) for k in kp])  # (T,)
    n = np.maximum(w0.sum(1), 1.0)
    uv_mean = (kp[..., :2] * w0[..., None]).sum(1) / n[:, None]
    X_mean = (X * w0[..., None]).sum(1) / n[:, None]
    spread_px = np.sqrt(((kp[..., :2] - uv_mean[:, None]) ** 2 * w0[..., None]).sum((1, 2)) / n)
    spread_m = np.sqrt(((X[..., :2] - X_mean[:, None, :2]) ** 2 * w0[..., None]).sum((1, 2)) / n)
    tz = 0.5 * (fx + fy) * spread_m / np.maximum(spread_px, 1.0) - X_mean[:, 2]
    t = np.stack([(uv_mean[:, 0] - cx) / fx * (tz + X_mean[:, 2]) - X_mean[:, 0],
                  (uv_mean[:, 1] - cy) / fy * (tz + X_mean[:, 2]) - X_mean[:, 1], tz], axis=1)
    for _ in range(iterations):
        Y = X + t[:, None]
        z = np.maximum(Y[..., 2], 0.1)
        r = np.stack([fx * Y[..., 0] / z + cx, fy * Y[..., 1] / z + cy], -1) - kp[..., :2]  # (T, K, 2)
        w = w0 / (1.0 + (np.linalg.norm(r, axis=-1) / scale[:, None]) ** 2)  # Cauchy IRLS weights
        J = np.zeros(r.shape + (3,))
        J[..., 0, 0] = fx / z
        J[..., 1, 1] = fy / z
        J[..., 0, 2] = -fx * Y[..., 0] / z**2
        J[..., 1, 2] = -fy * Y[..., 1] / z**2
        H = np.einsum("tk,tkai,tkaj->tij", w, J, J) + 1e-9 * np.eye(3)
        g = np.einsum("tk,tkai,tka->ti", w, J, r)
        t = t - np.linalg.solve(H, g[..., None])[..., 0]
    Y = X + t[:, None]
    z = np.maximum(Y[..., 2], 0.1)
    out = np.stack([fx * Y[..., 0] / z + cx, fy * Y[..., 1] / z + cy], -1)
    out[~usable] = np.nan
    out[~np.isfinite(lifted).all(-1)] = np.nan
    return out


def gated(fitter: MonocularFitter, keypoints: np.ndarray, lifted: np.ndarray | None, intrinsics) -> np.ndarray:
    """The keypoints ``fitter`` fits: ``gated_keypoints`` at its ``lift_gate``, or ``keypoints``
    themselves without lifted landmarks or with the gate off."""
    s = fitter.settings
    if lifted is None or s.lift_gate <= 0:
        return keypoints
    return gated_keypoints(keypoints, lifted, intrinsics, s.lift_gate, s.min_confidence)


def gated_keypoints(keypoints: np.ndarray, lifted: np.ndarray, intrinsics, gate: float,
                    min_confidence: float = 0.2) -> np.ndarray:
    """``keypoints`` ``(T, K, 3)`` with the confidence of each keypoint set to 0 where it lies more
    than ``gate`` of the person's height from the lifted pose's projection
    (``placed_projection``): detections that the lifting network, reading the whole window,
    puts elsewhere (mostly both ankles or both wrists found on one limb)."""
    kp = np.array(keypoints, dtype=np.float64, copy=True)
    projected = placed_projection(lifted, kp, intrinsics, min_confidence)
    height = np.array([person_height_px(k, min_confidence) for k in np.nan_to_num(kp, nan=0.0)])
    off = np.linalg.norm(projected - kp[..., :2], axis=-1) / height[:, None]
    kp[..., 2] = np.where(np.isfinite(off) & (off > gate), 0.0, kp[..., 2])
    return kp


def _lock_feet(fitter: MonocularFitter, camera_dofs: np.ndarray, floor, fps: float) -> np.ndarray:
    """The smoothed clip with the root shifted so its standing feet do not slide
    (``contacts.foot_lock_offsets``; the contacts found again on the smoothed motion)."""
    from videomocap.fitting import contacts as contact_model

    feet = np.array([fitter.kinematics.evaluate(d, jacobian=False)[0][list(FOOT_POINTS)] for d in camera_dofs])
    standing = contact_model.detect_contacts(feet, floor, fps, fitter.settings.contact_speed)
    shift = contact_model.foot_lock_offsets(feet, standing, floor)
    if fitter.settings.foot_lock_sigma > 0:
        from scipy.ndimage import gaussian_filter1d

        shift = gaussian_filter1d(shift, fitter.settings.foot_lock_sigma, axis=0, mode="nearest")
    out = camera_dofs.copy()
    for column in fitter.translation_columns:
        out[:, column] += shift[:, "xyz".index(fitter.skeleton.channels[column][1][1])]
    return out


def _fill_gaps(dofs: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """Unfitted frames take the nearest fitted frame's dofs (so every AMC frame is a pose)."""
    from videomocap.fitting.lifting import nearest_true

    return dofs[nearest_true(fitted)]


class LiveLift:
    """The causal lifting network in a live fit (``lifting.OnlineLifter``, default the shipped
    ``models/lifter_live.onnx``): ``step(keypoints)`` with one frame's ``(K, 3)`` keypoints returns
    the keypoints to fit (gated at ``fitter``'s ``lift_gate``, as offline) and that frame's lifted
    landmarks for ``fit(lifted=)``, scaled to ``fitter``'s body by the median lifted torso length
    of the last ``window`` lifted frames (offline: the clip's median), or None where the frame
    could not be lifted."""

    def __init__(self, fitter: MonocularFitter, intrinsics, lifter=None, window: int = 300):
        from collections import deque

        from videomocap.fitting import lifting

        self.fitter, self.intrinsics = fitter, tuple(float(v) for v in intrinsics)
        self.online = lifting.OnlineLifter(lifter if lifter is not None else lifting.shipped(lifting.LIVE_MODEL_PATH))
        self.torsos: deque[float] = deque(maxlen=int(window))

    def step(self, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        points = self.online.push(keypoints, self.intrinsics)
        if not np.isfinite(points).all():
            return keypoints, None
        self.torsos.append(float(torso_length(points)))
        lifted = points * (self.fitter._torso_m / max(float(np.median(self.torsos)), 1e-3))
        return gated(self.fitter, np.asarray(keypoints)[None], lifted[None], self.intrinsics)[0], lifted


def live_lift(fitter: MonocularFitter, intrinsics) -> LiveLift | None:
    """``LiveLift`` with the shipped causal lifter, or None when it is not shipped."""
    from videomocap.fitting import lifting

    return LiveLift(fitter, intrinsics) if lifting.LIVE_MODEL_PATH.exists() else None
