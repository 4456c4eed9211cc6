"""The denoiser: the most plausible clean motion under the prior, given noisy dofs.

Both modes solve the same MAP problem in the prior's decoupled coordinates ``u`` (principal
pose coordinates ``z`` and the root's features, ``BoundPrior.to_coordinates``)::

    sum_t,g  w[t, g] |x[t, g] - y[t, g]|^2 / s_g^2      data: per joint group g, robust weights
  + sum_t,i  u[t, i]^2 / var_i                          pose prior (Gaussian)
  + sum_t,i  (u[t+1, i] - 2 u[t, i] + u[t-1, i])^2 / q_i  motion prior (white accelerations)

``w = confidence * valid * cauchy(residual)`` (iteratively reweighted, so spikes such as swapped
limbs or flipped joints lose their pull); missing frames and occluded joints have ``w = 0``
and are filled by the priors. A per-frame weight shared by all pose groups makes the problem
separate into one pentadiagonal system per coordinate; unequal group weights within a frame
are handled by majorisation (the lighter groups' targets move towards the current estimate),
which keeps every step an exact banded solve.

- ``denoise`` (offline): whole-clip smoothing, a few reweighting rounds of banded solves
  (``O(T F)`` per round).
- ``OnlineDenoiser`` (live): the same model as a Kalman filter per coordinate (state
  ``(u[t], u[t-1])``, which reproduces the acceleration term exactly), robust gating against the
  prediction, and a fixed-lag Rauch-Tung-Striebel pass: ``push(frame)`` returns the frame
  ``lag`` frames back, which never changes once returned (causal).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solveh_banded
from scipy.ndimage import median_filter

from videomocap.prior.model import BoundPrior, MotionPrior, load_default
from videomocap.skeleton import Motion, Skeleton

ROBUST_SCALE = 3.0  # residuals beyond ~3 noise sigmas per dimension lose half their weight
MIN_ANGLE_STD = np.radians(0.25)
MIN_POSITION_STD = 0.001  # leg lengths (about 1 mm)


def _bind(prior: MotionPrior | BoundPrior | None, motion: Motion) -> BoundPrior:
    if prior is None:
        prior = load_default()
    if isinstance(prior, BoundPrior):
        if prior.skeleton is not motion.skeleton:
            prior = prior.prior.bind(motion.skeleton)
        return prior
    return prior.bind(motion.skeleton)


@dataclass(frozen=True)
class DenoiseSettings:
    """The denoiser's knobs (defaults chosen on train subjects by ``scripts/bench_prior.py``).

    ``accel_scale`` multiplies the prior's acceleration variances (they are measured with
    heavy tails, which a Gaussian over-states); ``pose_weight`` scales the per-frame pose
    term (the marginal pose Gaussian applied at every frame would otherwise count the same
    evidence once per frame); ``iterations`` of reweighting.
    """

    accel_scale: float = 0.03
    pose_weight: float = 0.01
    iterations: int = 8


class _Groups:
    """Joint groups of the features: one per prior joint (6 features), then root position (3)."""

    def __init__(self, bound: BoundPrior):
        fm = bound.features
        n = len(fm.joints)
        self.n = n + 1
        self.slices = [slice(6 * g, 6 * g + 6) for g in range(n)] + [slice(6 * n, 6 * n + 3)]
        self.dof_columns = [*fm.columns, fm.translation_columns[fm.translation_columns >= 0]]
        self.skeleton_joint = np.array([*fm.joints, 0])
        self.size = np.array([6] * n + [3], dtype=np.float64)
        # Group 0 is the root's rotation, the last the root's position; the rest are the pose.
        self.feature_group = np.concatenate([np.full(s.stop - s.start, g) for g, s in enumerate(self.slices)])

    def expand(self, per_group: np.ndarray) -> np.ndarray:
        """``(..., G)`` -> ``(..., F)`` by repeating each group's value over its features."""
        return per_group[..., self.feature_group]

    def reduce_sq(self, values: np.ndarray) -> np.ndarray:
        """``(..., F)`` -> ``(..., G)`` sums of squares per group."""
        return np.stack([np.sum(values[..., s] ** 2, axis=-1) for s in self.slices], axis=-1)


def _observations(
    bound: BoundPrior, dofs: np.ndarray, confidence: np.ndarray | None, groups: _Groups
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(features (T, F), weights (T, G), reference dofs (T, D))`` from noisy dofs with NaNs."""
    T = len(dofs)
    valid = np.stack([np.all(np.isfinite(dofs[:, cols]), axis=1) for cols in groups.dof_columns], axis=1)
    weights = valid.astype(np.float64)
    if confidence is not None:
        confidence = np.asarray(confidence, dtype=np.float64)
        if confidence.shape != (T, bound.skeleton.n_joints):
            raise ValueError(f"confidence must have shape ({T}, {bound.skeleton.n_joints}), got {confidence.shape}")
        weights = weights * np.clip(np.nan_to_num(confidence[:, groups.skeleton_joint]), 0.0, 1.0)
    reference = _interpolate(dofs)
    features = bound.features.features(reference)
    return features, weights, reference


def _interpolate(values: np.ndarray) -> np.ndarray:
    """NaNs filled per column by linear interpolation in time (held at the ends; 0 if all NaN)."""
    out = np.array(values, dtype=np.float64)
    t = np.arange(len(out))
    for c in range(out.shape[1]):
        bad = ~np.isfinite(out[:, c])
        if bad.all():
            out[:, c] = 0.0
        elif bad.any():
            out[bad, c] = np.interp(t[bad], t[~bad], out[~bad, c])
    return out


def _noise_var(features: np.ndarray, weights: np.ndarray, groups: _Groups) -> np.ndarray:
    """``(G,)`` noise variance per feature of each group, from robust second differences.

    White noise of variance ``s^2`` gives second differences of variance ``6 s^2``; the median
    over frames of a group's squared norm, divided by the chi-square median of its size, makes
    it robust to spikes and to the motion's own (sparse) accelerations. Pose groups share the
    median of their estimates (one noise level for the whole body), floored.
    """
    ok = (weights > 0).astype(np.float64)
    triple = ok[2:] * ok[1:-1] * ok[:-2]
    accel = features[2:] - 2 * features[1:-1] + features[:-2]
    norms = groups.reduce_sq(accel)
    out = np.empty(groups.n)
    for g in range(groups.n):
        samples = norms[triple[:, g] > 0, g]
        chi2_median = groups.size[g] * (1 - 2 / (9 * groups.size[g])) ** 3  # Wilson-Hilferty
        out[g] = np.median(samples) / chi2_median / 6.0 if samples.size else np.nan
    pose = out[1:-1]
    shared = np.nanmedian(pose) if np.isfinite(pose).any() else MIN_ANGLE_STD**2
    out[1:-1] = np.maximum(np.where(np.isfinite(pose), pose, shared), shared * 0.25)
    out[:-1] = np.maximum(np.nan_to_num(out[:-1], nan=shared), MIN_ANGLE_STD**2)
    out[-1] = max(np.nan_to_num(out[-1], nan=MIN_POSITION_STD**2), MIN_POSITION_STD**2)
    return out


def _robust_weights(
    x: np.ndarray, y: np.ndarray, base: np.ndarray, noise_var: np.ndarray, groups: _Groups
) -> np.ndarray:
    r2 = groups.reduce_sq(x - y) / (noise_var * groups.size)
    return base / (1.0 + r2 / ROBUST_SCALE**2)


def _banded_solve(diagonal: np.ndarray, inverse_q: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``(diag(diagonal[:, i]) + D^T D / q_i) u_i = rhs_i`` for every column ``i``.

    ``diagonal``, ``rhs`` ``(T, F)``; ``inverse_q`` ``(F,)``; ``D`` the second difference.
    """
    T, F = rhs.shape
    out = np.empty_like(rhs)
    if T < 3:
        return rhs / np.maximum(diagonal, 1e-12)
    dtd0 = np.full(T, 6.0)
    dtd0[[0, -1]] = 1.0
    dtd0[[1, -2]] = 5.0 if T > 3 else dtd0[[1, -2]]
    if T == 3:
        dtd0[:] = [1.0, 4.0, 1.0]
    dtd1 = np.full(T - 1, -4.0)
    dtd1[[0, -1]] = -2.0
    dtd2 = np.ones(T - 2)
    ab = np.zeros((3, T))
    for i in range(F):
        ab[0, 2:] = dtd2 * inverse_q[i]
        ab[1, 1:] = dtd1 * inverse_q[i]
        ab[2] = dtd0 * inverse_q[i] + diagonal[:, i] + 1e-10
        out[:, i] = solveh_banded(ab, rhs[:, i], check_finite=False)
    return out


def denoise_dofs(
    bound: BoundPrior,
    dofs: np.ndarray,
    fps: float,
    confidence: np.ndarray | None = None,
    *,
    noise_std: float | None = None,
    settings: DenoiseSettings | None = None,
) -> np.ndarray:
    """Offline MAP denoising of ``dofs`` ``(T, D)`` (radians, metres; NaN = missing) at ``fps``.

    ``confidence`` ``(T, J)`` in ``[0, 1]`` per skeleton joint (a bone's rotation and, for the
    root, its position); ``noise_std`` (radians-equivalent in the 6D features) overrides the
    estimate from the data. Returns clean ``(T, D)`` dofs, every frame filled.
    """
    settings = settings or DenoiseSettings()
    dofs = np.asarray(dofs, dtype=np.float64)
    if dofs.ndim != 2 or dofs.shape[1] != bound.skeleton.n_dofs:
        raise ValueError(f"dofs must have shape (T, {bound.skeleton.n_dofs}), got {dofs.shape}")
    groups = _Groups(bound)
    y, base, reference = _observations(bound, dofs, confidence, groups)
    if not np.any(base > 0):
        raise ValueError("every frame is missing: nothing to denoise")
    noise_var = _noise_var(y, base, groups)
    if noise_std is not None:
        noise_var[:-1] = max(noise_std**2, MIN_ANGLE_STD**2)
    # Robust start: a running median over valid samples (interpolated) discards short spikes.
    x = median_filter(y, size=(9, 1), mode="nearest")
    inverse_q = 1.0 / (bound.accel_var(fps) * settings.accel_scale)
    inverse_var = settings.pose_weight / bound.pose_var
    P = bound.prior.n_pose
    for _ in range(settings.iterations):
        precision = _robust_weights(x, y, base, noise_var, groups) / noise_var
        # One precision per frame for all pose groups (they mix in z), the largest: lighter
        # groups' targets move towards the current estimate (majorisation, exact at the fixed point).
        shared = precision.copy()
        shared[:, 1:-1] = precision[:, 1:-1].max(axis=1, keepdims=True)
        ratio = np.divide(precision, shared, out=np.zeros_like(precision), where=shared > 0)
        target = bound.to_coordinates(x + groups.expand(ratio) * (y - x))
        u_precision = np.empty_like(target)
        u_precision[:, :P] = shared[:, 1:2]
        u_precision[:, P : P + 6] = shared[:, :1]
        u_precision[:, P + 6 :] = shared[:, -1:]
        u = _banded_solve(u_precision + inverse_var, inverse_q, u_precision * target)
        x = bound.from_coordinates(u)
    return bound.features.to_dofs(x, reference=median_filter(reference, size=(9, 1), mode="nearest"))


def denoise(
    motion: Motion,
    prior: MotionPrior | BoundPrior | None = None,
    *,
    confidence: np.ndarray | None = None,
    noise_std: float | None = None,
    settings: DenoiseSettings | None = None,
) -> Motion:
    """Offline denoising of a whole clip (see ``denoise_dofs``); the shipped prior by default."""
    bound = _bind(prior, motion)
    clean = denoise_dofs(bound, motion.dofs, motion.fps, confidence, noise_std=noise_std, settings=settings)
    return Motion(motion.skeleton, clean, motion.fps)


class OnlineDenoiser:
    """Causal denoising with a fixed lag, for live capture: one frame in, one (older) frame out.

    ``d = OnlineDenoiser(skeleton, fps, lag=8)``; ``d.push(dofs, confidence)`` with ``dofs``
    ``(D,)`` (NaN entries or ``None`` = missing) and ``confidence`` ``(J,)`` returns the clean
    dofs of frame ``t - lag`` (``None`` for the first ``lag`` frames); ``d.flush()`` returns the
    last ``lag`` frames at the end. An output depends only on frames up to ``t``. The noise
    level is estimated from the last ``noise_window`` frames (or fixed by ``noise_std``).
    """

    def __init__(
        self,
        skeleton: Skeleton,
        fps: float,
        prior: MotionPrior | BoundPrior | None = None,
        *,
        lag: int = 8,
        noise_std: float | None = None,
        noise_window: int = 120,
        settings: DenoiseSettings | None = None,
    ):
        if prior is None:
            prior = load_default()
        self.bound = prior if isinstance(prior, BoundPrior) else prior.bind(skeleton)
        if self.bound.skeleton is not skeleton:
            self.bound = self.bound.prior.bind(skeleton)
        self.settings = settings or DenoiseSettings()
        self.fps = float(fps)
        self.lag = int(lag)
        self.groups = _Groups(self.bound)
        self.noise_std = noise_std
        self.q = self.bound.accel_var(fps) * self.settings.accel_scale
        self.inverse_var = self.settings.pose_weight / self.bound.pose_var
        self._window = deque(maxlen=max(noise_window, 3))  # (features, weights) of recent frames
        self._noise = None
        self._state: tuple[np.ndarray, np.ndarray] | None = None  # mean (F, 2), cov (F, 3)
        # The first ``look`` frames of the lag serve the robust median, the rest the smoother.
        self.look = min(4, self.lag)
        self.smooth_lag = self.lag - self.look
        self._pending: deque = deque(maxlen=2 * self.look + 1)
        self._history: deque = deque(maxlen=self.smooth_lag + 1)  # (filtered mean, cov, predicted mean, cov)
        self._references: deque = deque(maxlen=self.smooth_lag + 1)
        self._ingested = 0
        self._emitted = 0
        self._last_reference = np.zeros(skeleton.n_dofs)
        self._frames = 0
        self._basis_sq = self.bound.prior.basis**2

    def _noise_var(self) -> np.ndarray:
        # Re-estimated every few frames (a median over the window costs ~0.1 ms).
        if self._noise is None or self._frames % 8 == 0:
            y = np.asarray([f for f, _ in self._window])
            w = np.asarray([w for _, w in self._window])
            if len(y) >= 3:
                self._noise = _noise_var(y, w, self.groups)
            else:
                self._noise = np.r_[np.full(self.groups.n - 1, np.radians(3.0) ** 2), 0.01**2]
            if self.noise_std is not None:
                self._noise[:-1] = max(self.noise_std**2, MIN_ANGLE_STD**2)
        return self._noise

    def push(self, dofs: np.ndarray | None, confidence: np.ndarray | None = None) -> np.ndarray | None:
        """Add frame ``t``; return the clean dofs ``(D,)`` of frame ``t - lag`` (or None)."""
        bound, groups = self.bound, self.groups
        D = bound.skeleton.n_dofs
        frame = np.full(D, np.nan) if dofs is None else np.asarray(dofs, dtype=np.float64).reshape(D)
        valid = np.array([np.all(np.isfinite(frame[cols])) for cols in groups.dof_columns], dtype=np.float64)
        if confidence is not None:
            conf = np.clip(np.nan_to_num(np.asarray(confidence, dtype=np.float64)), 0.0, 1.0)
            valid = valid * conf[groups.skeleton_joint]
        reference = np.where(np.isfinite(frame), frame, self._last_reference)
        self._last_reference = reference
        y = bound.features.features(reference)
        self._window.append((y, valid))
        self._pending.append((y, valid, reference))
        self._frames += 1
        if len(self._pending) <= self.look:
            return None
        return self._ingest(len(self._pending) - 1 - self.look)

    def _ingest(self, position: int) -> np.ndarray | None:
        """Filter pending frame ``position`` (robust weights from the pending window's median)."""
        bound, groups = self.bound, self.groups
        y, valid, reference = self._pending[position]
        noise_var = self._noise_var()
        P = bound.prior.n_pose
        # Robust weights against the running median of the frames around this one (causal:
        # only ``look`` frames ahead, inside the lag); a median keeps monotone motion exact.
        window = np.asarray([f for f, _, _ in self._pending])
        seen = np.asarray([w for _, w, _ in self._pending]) > 0
        weights = valid.copy()
        if len(window) >= 3:
            medians = np.empty_like(y)
            for g, sl in enumerate(groups.slices):
                rows = window[seen[:, g], sl]
                medians[sl] = np.median(rows, axis=0) if len(rows) >= 3 else y[sl]
            r2 = groups.reduce_sq(y - medians) / (noise_var * groups.size)
            weights = valid / (1.0 + r2 / ROBUST_SCALE**2)
        if self._state is None:
            # Start at the observation with a broad variance (the prior's, or 1 for the root).
            u0 = bound.to_coordinates(y)
            big = np.where(np.isfinite(bound.pose_var), bound.pose_var, 1.0)
            mean = np.stack([u0, u0], axis=1)
            cov = np.stack([big, big * 0.99, big], axis=1)
        else:
            m, c = self._state
            # Transition (u_t, u_{t-1}) -> (2 u_t - u_{t-1} + w, u_t), w ~ N(0, q).
            mean = np.stack([2 * m[:, 0] - m[:, 1], m[:, 0]], axis=1)
            p00, p01, p11 = c[:, 0], c[:, 1], c[:, 2]
            cov = np.stack([4 * p00 - 4 * p01 + p11 + self.q, 2 * p00 - p01, p00], axis=1)
        predicted_mean, predicted_cov = mean, cov
        x_pred = bound.from_coordinates(mean[:, 0])
        precision = weights / noise_var
        shared = precision.copy()
        shared[1:-1] = precision[1:-1].max()
        ratio = np.divide(precision, shared, out=np.zeros_like(precision), where=shared > 0)
        u_target = bound.to_coordinates(x_pred + groups.expand(ratio) * (y - x_pred))
        u_precision = np.empty(len(u_target))
        u_precision[:P] = shared[1]
        u_precision[P : P + 6] = shared[0]
        u_precision[P + 6 :] = shared[-1]
        # The data and the pose prior (mean 0) as one scalar measurement of u_t per coordinate.
        obs_precision = u_precision + self.inverse_var
        has = obs_precision > 0
        obs_value = np.divide(u_precision * u_target, obs_precision, out=np.zeros_like(u_target), where=has)
        s = cov[:, 0] + np.divide(1.0, obs_precision, out=np.full_like(u_target, np.inf), where=has)
        k0 = np.where(has, cov[:, 0] / s, 0.0)
        k1 = np.where(has, cov[:, 1] / s, 0.0)
        innovation = np.where(has, obs_value - mean[:, 0], 0.0)
        new_mean = mean + np.stack([k0, k1], axis=1) * innovation[:, None]
        new_cov = np.stack([(1 - k0) * cov[:, 0], (1 - k0) * cov[:, 1], cov[:, 2] - k1 * cov[:, 1]], axis=1)
        self._state = (new_mean, new_cov)
        self._history.append((new_mean, new_cov, predicted_mean, predicted_cov))
        self._references.append(reference)
        self._ingested += 1
        if len(self._history) <= self.smooth_lag:
            return None
        self._emitted += 1
        return self._smoothed(0)

    def _smoothed(self, index: int) -> np.ndarray:
        """The RTS-smoothed dofs of history entry ``index`` given everything pushed so far."""
        history = list(self._history)
        sm = history[-1][0]
        for n in range(len(history) - 2, index - 1, -1):
            fm, fc = history[n][0], history[n][1]
            pm, pc = history[n + 1][2], history[n + 1][3]
            # G = Pf A^T Pp^-1 with A = [[2, -1], [1, 0]], per coordinate (2 x 2 closed forms).
            a00, a01, a11 = fc[:, 0], fc[:, 1], fc[:, 2]
            c00 = 2 * a00 - a01
            c01 = a00
            c10 = 2 * a01 - a11
            c11 = a01
            b00, b01, b11 = pc[:, 0], pc[:, 1], pc[:, 2]
            det = b00 * b11 - b01 * b01
            det = np.where(np.abs(det) > 1e-300, det, 1e-300)
            i00, i01, i11 = b11 / det, -b01 / det, b00 / det
            g00 = c00 * i00 + c01 * i01
            g01 = c00 * i01 + c01 * i11
            g10 = c10 * i00 + c11 * i01
            g11 = c10 * i01 + c11 * i11
            d0 = sm[:, 0] - pm[:, 0]
            d1 = sm[:, 1] - pm[:, 1]
            # Only the means are needed (the smoothed covariances do not feed back).
            sm = fm + np.stack([g00 * d0 + g01 * d1, g10 * d0 + g11 * d1], axis=1)
        x = self.bound.from_coordinates(sm[:, 0])
        reference = self._references[index]
        return self.bound.features.to_dofs(x[None], reference=reference[None])[0]

    def flush(self) -> list[np.ndarray]:
        """The clean dofs of the frames still held back (the last ``lag``), oldest first."""
        out = []
        waiting = self._frames - self._ingested  # the newest ``waiting`` pending frames
        for position in range(len(self._pending) - waiting, len(self._pending)):
            frame = self._ingest(position)
            if frame is not None:
                out.append(frame)
        first = len(self._history) - (self._ingested - self._emitted)
        out.extend(self._smoothed(i) for i in range(first, len(self._history)))
        self._emitted = self._ingested
        return out


def denoise_online(
    motion: Motion,
    prior: MotionPrior | BoundPrior | None = None,
    *,
    confidence: np.ndarray | None = None,
    lag: int = 8,
    noise_std: float | None = None,
    settings: DenoiseSettings | None = None,
) -> Motion:
    """Run ``OnlineDenoiser`` over a clip frame by frame (as live capture would) and collect it."""
    bound = _bind(prior, motion)
    denoiser = OnlineDenoiser(motion.skeleton, motion.fps, bound, lag=lag, noise_std=noise_std, settings=settings)
    out = []
    for t in range(motion.n_frames):
        frame = denoiser.push(motion.dofs[t], None if confidence is None else confidence[t])
        if frame is not None:
            out.append(frame)
    out.extend(denoiser.flush())
    return Motion(motion.skeleton, np.asarray(out).reshape(motion.n_frames, -1), motion.fps)
