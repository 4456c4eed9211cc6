"""The denoiser: the most plausible clean motion under the prior, given noisy dofs.

Both modes minimise the same negative log-posterior over the clip's features ``x``
(``features.FeatureMap``: 6D local rotations, root position in leg lengths)::

    1/2 sum_t,g  w[t, g] |x[t, g] - y[t, g]|^2 / s_g^2                 data, per joint group g
  + 1/2 sum_t,f  (x[t+1, f] - 2 x[t, f] + x[t-1, f])^2 / q_f           motion prior
  + 1/2 pose_weight sum_t (x[t] - m)^T Lambda (x[t] - m)              pose prior

``q_f`` is the prior's acceleration covariance (learned in its principal coordinates) on
feature ``f``, scaled (``DenoiseSettings.accel_scale``); ``Lambda`` the pose precision, centred
on the clip's own median pose ``m`` (a new performer's rest posture is not noise);
``s_g^2`` the noise level of each group, estimated from the clip's fourth differences;
``w = confidence * valid * cauchy(residual)``, iteratively reweighted, so spikes (swapped
limbs, flipped joints) lose their pull; missing frames and occluded joints have ``w = 0`` and
are filled by the priors. The pose term is majorised by a diagonal at the current estimate,
so each reweighting round is one pentadiagonal solve per feature (``O(T F)``), exact whatever
the mix of noise levels across joints.

- ``denoise`` (offline): whole-clip smoothing, a few reweighting rounds.
- ``OnlineDenoiser`` (live): the same model as a Kalman filter per feature (state
  ``(x[t], x[t-1])``, which reproduces the acceleration term exactly), robust weights against
  a running median that looks ``min(4, lag)`` frames ahead, and a fixed-lag Rauch-Tung-Striebel
  pass over the rest of the lag: ``push(frame)`` returns the frame ``lag`` frames back, which
  never changes once returned (causal).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solveh_banded
from scipy.ndimage import median_filter

from videomocap.prior.model import BoundPrior, MotionPrior, load_default
from videomocap.skeleton import Motion, Skeleton

CENTRE_POSE = True  # centre the pose term on the clip's median pose
ROBUST_SCALE = 3.0  # residuals beyond ~3 noise sigmas per dimension lose half their weight
MIN_ANGLE_STD = np.radians(0.03)
NOISE_DIFFERENCE = (1.0, -4.0, 6.0, -4.0, 1.0)  # fourth difference
MIN_POSITION_STD = 0.0002  # leg lengths (about 0.2 mm)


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

    ``accel_scale`` multiplies the prior's acceleration variances (measured with heavy tails,
    which a Gaussian over-states); ``pose_weight`` scales the per-frame pose term (the
    marginal pose Gaussian at every frame would count the same evidence once per frame);
    ``iterations`` of reweighting. Chosen leave-one-subject-out on train clips (16_15, 127_07,
    05_02, 14_06; the val subjects never): ``accel_scale`` 0.01 was best for Gaussian noise,
    0.03 for IK jitter and the mix; ``pose_weight`` 0.01 is neutral there and larger weights
    cost accuracy (0.3: +4 mm on IK jitter).
    """

    accel_scale: float = 0.02
    pose_weight: float = 0.01
    position_accel_scale: float | None = None  # the root position's, if not ``accel_scale``
    iterations: int = 8


class _PoseStep:
    """The pose term ``w/2 (x - mean)^T Lambda (x - mean)`` majorised at ``x_k`` by ``L/2 |x - x_k|^2``
    plus its gradient (``L`` = the largest eigenvalue of ``w Lambda``): returns the diagonal
    ``(..., F)`` to add and the gradient ``(..., F)`` (zero outside the pose features)."""

    def __init__(self, bound: BoundPrior, weight: float, centre: bool = CENTRE_POSE):
        self.bound = bound
        self.weight = weight
        self.centre = centre
        self.bound_value = weight / float(bound.prior.var.min())

    def __call__(self, x: np.ndarray, mean: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        extra = np.zeros(x.shape[-1])
        shift = np.zeros_like(x)
        if self.weight > 0:
            bound = self.bound
            if mean is None:
                mean = np.median(x[..., bound.pose], axis=0) if self.centre and x.ndim == 2 else bound.prior.mean
            extra[bound.pose] = self.bound_value
            shift[..., bound.pose] = self.weight * ((x[..., bound.pose] - mean) @ bound._precision)
        return extra, shift


def _accel_scales(bound: BoundPrior, settings: DenoiseSettings) -> np.ndarray:
    scales = np.full(bound.features.n_features, settings.accel_scale)
    if settings.position_accel_scale is not None:
        scales[-3:] = settings.position_accel_scale
    return scales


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

    White noise of variance ``s^2`` gives fourth differences of variance ``70 s^2``, while the
    smooth motion itself hardly passes; a group's squared norms are averaged over frames
    without those beyond ten times their median (spikes). Pose groups share the
    median of their estimates (one noise level for the whole body), floored.
    """
    ok = weights > 0
    T = len(features)
    k = len(NOISE_DIFFERENCE) - 1
    if T <= k:
        return np.r_[np.full(groups.n - 1, MIN_ANGLE_STD**2), MIN_POSITION_STD**2]
    # High-order differences: white noise passes with gain sum(c^2), smooth motion hardly at all.
    accel = sum(c * features[i : T - k + i] for i, c in enumerate(NOISE_DIFFERENCE))
    triple = np.ones((T - k, groups.n), dtype=bool)
    for i in range(k + 1):
        triple &= ok[i : T - k + i]
    gain = float(np.sum(np.square(NOISE_DIFFERENCE)))
    norms = groups.reduce_sq(accel)
    out = np.empty(groups.n)
    for g in range(groups.n):
        samples = norms[triple[:, g], g]
        if not samples.size:
            out[g] = np.nan
            continue
        # A mean without the outliers (spikes are orders of magnitude beyond 10 medians):
        # unbiased whatever the noise's shape inside the group, unlike a median.
        kept = samples[samples <= 10.0 * np.median(samples)]
        out[g] = np.mean(kept) / (gain * groups.size[g])
    pose = out[1:-1]
    shared = np.nanmedian(pose) if np.isfinite(pose).any() else MIN_ANGLE_STD**2
    out[1:-1] = np.maximum(np.where(np.isfinite(pose), pose, shared), shared * 0.25)
    out[:-1] = np.maximum(np.nan_to_num(out[:-1], nan=shared), MIN_ANGLE_STD**2)
    # The root's rotation too: left sharp while the legs' local rotations are smoothed, the
    # legs' world motion would lose the compensation it has in the data (measured on train
    # clips 16_15, 05_02, 127_07: IK jitter's acceleration error).
    out[0] = max(out[0], 0.25 * shared)
    out[-1] = max(np.nan_to_num(out[-1], nan=MIN_POSITION_STD**2), MIN_POSITION_STD**2)
    return out


def _robust_weights(
    x: np.ndarray, y: np.ndarray, base: np.ndarray, noise_var: np.ndarray, groups: _Groups
) -> np.ndarray:
    r2 = groups.reduce_sq(x - y) / (noise_var * groups.size)
    return base / (1.0 + r2 / ROBUST_SCALE**2)


def _banded_solve(
    diagonal: np.ndarray, inverse_q: np.ndarray, rhs: np.ndarray, accel_weights: np.ndarray | None = None
) -> np.ndarray:
    """Solve ``(diag(diagonal[:, i]) + D^T W_i D / q_i) u_i = rhs_i`` for every column ``i``.

    ``diagonal``, ``rhs`` ``(T, F)``; ``inverse_q`` ``(F,)``; ``D`` the second difference;
    ``accel_weights`` ``(T - 2, F)`` per-acceleration weights ``W`` (ones if None).
    """
    T, F = rhs.shape
    if T < 3:
        return rhs / np.maximum(diagonal, 1e-12)
    w = np.ones((T - 2, F)) if accel_weights is None else accel_weights
    w = w * inverse_q
    # D^T W D: row r of D covers frames r, r+1, r+2 with (1, -2, 1).
    main = np.zeros((T, F))
    main[:-2] += w
    main[1:-1] += 4 * w
    main[2:] += w
    first = np.zeros((T - 1, F))
    first[:-1] -= 2 * w
    first[1:] -= 2 * w
    second = w
    out = np.empty_like(rhs)
    ab = np.zeros((3, T))
    main = main + diagonal + 1e-10
    for i in range(F):
        ab[0, 2:] = second[:, i]
        ab[1, 1:] = first[:, i]
        ab[2] = main[:, i]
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
    inverse_q = 1.0 / (bound.feature_accel_var(fps) * _accel_scales(bound, settings))
    pose_step = _PoseStep(bound, settings.pose_weight)
    for _ in range(settings.iterations):
        precision = groups.expand(_robust_weights(x, y, base, noise_var, groups) / noise_var)
        # The pose prior's quadratic, majorised by a diagonal at the current estimate, keeps
        # every feature's system separate (heterogeneous noise is then solved exactly).
        extra, shift = pose_step(x)
        x = _banded_solve(precision + extra, inverse_q, precision * y + extra * x - shift)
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
        self.q = self.bound.feature_accel_var(fps) * _accel_scales(self.bound, self.settings)
        self._pose_step = _PoseStep(self.bound, self.settings.pose_weight)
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
        self._pose_mean = self.bound.prior.mean.copy()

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
            # Start at the observation with a broad variance.
            mean = np.stack([y, y], axis=1)
            cov = np.stack([np.ones_like(y), np.full_like(y, 0.99), np.ones_like(y)], axis=1)
        else:
            m, c = self._state
            # Transition (x_t, x_{t-1}) -> (2 x_t - x_{t-1} + w, x_t), w ~ N(0, q), per feature.
            mean = np.stack([2 * m[:, 0] - m[:, 1], m[:, 0]], axis=1)
            p00, p01, p11 = c[:, 0], c[:, 1], c[:, 2]
            cov = np.stack([4 * p00 - 4 * p01 + p11 + self.q, 2 * p00 - p01, p00], axis=1)
        predicted_mean, predicted_cov = mean, cov
        x_pred = mean[:, 0]
        precision = groups.expand(weights / noise_var)
        # The pose term, majorised at the prediction around a running mean pose (as offline).
        if self.settings.pose_weight > 0:
            seen_pose = valid[1:-1].min() > 0
            if seen_pose:
                self._pose_mean += (y[bound.pose] - self._pose_mean) / min(self._frames, 240)
            extra, shift = self._pose_step(x_pred, self._pose_mean)
        else:
            extra, shift = np.zeros_like(y), np.zeros_like(y)
        # Data and pose term fused into one scalar measurement of x_t per feature.
        obs_precision = precision + extra
        has = obs_precision > 0
        obs_value = np.divide(precision * y + extra * x_pred - shift, obs_precision, out=np.zeros_like(y), where=has)
        s = cov[:, 0] + np.divide(1.0, obs_precision, out=np.full_like(y, np.inf), where=has)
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
        x = sm[:, 0]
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
