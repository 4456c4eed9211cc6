"""The motion prior: a Gaussian pose prior and linear-Gaussian dynamics, built from AMC clips.

Model (features from ``features.FeatureMap``: 6D local rotations, root position / leg length):

- **pose prior**: the non-root rotation features ``x`` are Gaussian, ``x ~ N(mean, V diag(var) V^T)``;
  ``z = V^T (x - mean)`` are its principal coordinates (``var`` floored, so directions the data
  never move in still cost, but finitely);
- **motion prior**: each coordinate ``u`` (``z`` and the 9 root features) has white
  accelerations, ``u[t+1] - 2 u[t] + u[t-1] ~ N(0, accel_var * (120 / fps)**4)`` (variances
  measured at 120 fps, rescaled to the clip's rate);
- **joint limits**: a quadratic penalty beyond the ASF limits of the skeleton at hand
  (``limit_std`` radians per unit of NLL curvature).

Every term is a function of the dofs through the feature map, so ``BoundPrior`` (the prior on
one skeleton) gives the negative log-likelihood and its gradient w.r.t. the dofs, batched:
``pose_nll`` for ``(N, D)`` poses and ``window_nll`` for ``(N, W, D)`` windows.

Building is a map-reduce over clips: ``clip_statistics`` (one clip -> sums, a pure function
a batch engine can map) and ``PriorStatistics.__add__``; ``MotionPrior.from_statistics``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from videomocap.atomic import atomic_path
from videomocap.prior.features import FeatureMap
from videomocap.skeleton import Motion, Skeleton

REFERENCE_FPS = 120.0
CHUNK = 256  # poses per internal batch in the NLL (cache-sized)
FORMAT_VERSION = 1
# The CMU skeleton's rotating bones, root first (the prior's joints, by name).
CMU_JOINTS = (
    "root lfemur ltibia lfoot ltoes rfemur rtibia rfoot rtoes lowerback upperback thorax lowerneck "
    "upperneck head lclavicle lhumerus lradius lwrist lhand lfingers lthumb rclavicle rhumerus rradius "
    "rwrist rhand rfingers rthumb"
).split()


@dataclass
class PriorStatistics:
    """Sufficient statistics of clips: sums over frames of features and of their products.

    ``n`` frames, ``sum_x`` ``(F,)``, ``sum_xx`` ``(F, F)``; ``n_accel`` second differences at
    120 fps with ``sum_aa`` ``(F, F)``; ``clips`` ``[(name, frames)]``. Adding two merges them.
    """

    joints: tuple[str, ...]
    n: int
    sum_x: np.ndarray
    sum_xx: np.ndarray
    n_accel: int
    sum_aa: np.ndarray
    clips: list[tuple[str, int]]

    def __add__(self, other: PriorStatistics) -> PriorStatistics:
        if self.joints != other.joints:
            raise ValueError("statistics over different joints cannot be added")
        return PriorStatistics(
            self.joints,
            self.n + other.n,
            self.sum_x + other.sum_x,
            self.sum_xx + other.sum_xx,
            self.n_accel + other.n_accel,
            self.sum_aa + other.sum_aa,
            self.clips + other.clips,
        )

    def __sub__(self, other: PriorStatistics) -> PriorStatistics:
        """Remove ``other``'s clips (leave-one-subject-out from one pass over the data)."""
        names = {name for name, _ in other.clips}
        return PriorStatistics(
            self.joints,
            self.n - other.n,
            self.sum_x - other.sum_x,
            self.sum_xx - other.sum_xx,
            self.n_accel - other.n_accel,
            self.sum_aa - other.sum_aa,
            [clip for clip in self.clips if clip[0] not in names],
        )


def clip_statistics(motion: Motion, name: str = "", joints: tuple[str, ...] = tuple(CMU_JOINTS)) -> PriorStatistics:
    """The ``PriorStatistics`` of one clip (pure: the per-clip unit of a build)."""
    features = FeatureMap.for_skeleton(motion.skeleton, joints).features(motion.dofs)
    F = features.shape[1]
    # Second differences per frame^2 scale with 1 / fps^2: rescale to 120 fps frames.
    accel = (features[2:] - 2 * features[1:-1] + features[:-2]) * (motion.fps / REFERENCE_FPS) ** 2
    return PriorStatistics(
        joints=tuple(joints),
        n=len(features),
        sum_x=features.sum(0),
        sum_xx=features.T @ features,
        n_accel=len(accel),
        sum_aa=accel.T @ accel if len(accel) else np.zeros((F, F)),
        clips=[(name, len(features))],
    )


@dataclass(frozen=True, eq=False)
class MotionPrior:
    """A built prior (see the module docstring); ``bind(skeleton)`` to evaluate it.

    Arrays: ``mean`` ``(P,)`` and ``basis`` ``(P, P)`` (columns = principal directions) and
    ``var`` ``(P,)`` of the ``P = 6 (len(joints) - 1)`` pose features; ``accel_var`` ``(P + 9,)``
    for ``z`` then the root's 6D and position features, at 120 fps.
    """

    joints: tuple[str, ...]
    mean: np.ndarray
    basis: np.ndarray
    var: np.ndarray
    accel_var: np.ndarray
    limit_std: float = np.radians(3.0)

    @property
    def n_pose(self) -> int:
        return len(self.mean)

    @classmethod
    def from_statistics(
        cls, stats: PriorStatistics, *, var_floor: float = 1e-4, accel_floor: float = 1e-8
    ) -> MotionPrior:
        P = 6 * (len(stats.joints) - 1)
        # Features are root 6D first (joint 0), then the pose joints, then root position.
        pose = slice(6, 6 + P)
        mean = stats.sum_x[pose] / stats.n
        cov = stats.sum_xx[pose, pose] / stats.n - np.outer(mean, mean)
        var, basis = np.linalg.eigh((cov + cov.T) / 2)
        var, basis = var[::-1], basis[:, ::-1]
        # Deterministic signs: the largest entry of each direction positive.
        signs = np.sign(basis[np.argmax(np.abs(basis), axis=0), np.arange(P)])
        basis = basis * np.where(signs == 0, 1.0, signs)
        var = np.maximum(var, var_floor)
        aa = stats.sum_aa / max(stats.n_accel, 1)
        accel_pose = np.einsum("fi,fg,gi->i", basis, aa[pose, pose], basis)
        root = np.r_[0:6, 6 + P : 9 + P]
        accel_var = np.maximum(np.r_[accel_pose, np.diag(aa)[root]], accel_floor)
        return cls(tuple(stats.joints), mean, basis, var, accel_var)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (no pickled objects), atomically and byte-for-byte reproducibly.

        The archive is written entry by entry with a fixed timestamp (``numpy.savez`` stamps
        the current time), so the same build gives the same sha256.
        """
        import zipfile

        path = Path(path)
        arrays = dict(
            format_version=np.array(FORMAT_VERSION),
            joints=np.array(self.joints),
            mean=self.mean,
            basis=self.basis,
            var=self.var,
            accel_var=self.accel_var,
            limit_std=np.array(self.limit_std),
        )
        with atomic_path(path, suffix=".tmp.npz") as tmp:
            with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
                for name, array in arrays.items():
                    info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                    info.compress_type = zipfile.ZIP_DEFLATED
                    with archive.open(info, "w") as handle:
                        np.lib.format.write_array(handle, np.asarray(array, order="C"), allow_pickle=False)

    @classmethod
    def load(cls, path: str | Path) -> MotionPrior:
        """Read a prior written by ``save`` (``allow_pickle=False``); ``FormatError`` if malformed."""
        from videomocap.errors import FormatError

        try:
            with np.load(path, allow_pickle=False) as data:
                if int(data["format_version"]) != FORMAT_VERSION:
                    raise FormatError(
                        path, None, f"prior format {int(data['format_version'])}, expected {FORMAT_VERSION}"
                    )
                prior = cls(
                    joints=tuple(str(j) for j in data["joints"]),
                    mean=data["mean"].astype(np.float64),
                    basis=data["basis"].astype(np.float64),
                    var=data["var"].astype(np.float64),
                    accel_var=data["accel_var"].astype(np.float64),
                    limit_std=float(data["limit_std"]),
                )
        except (KeyError, ValueError, OSError) as error:
            if isinstance(error, FormatError):
                raise
            raise FormatError(path, None, f"not a videomocap prior: {error}") from None
        P = 6 * (len(prior.joints) - 1)
        if prior.mean.shape != (P,) or prior.basis.shape != (P, P) or prior.accel_var.shape != (P + 9,):
            raise FormatError(path, None, "prior arrays have inconsistent shapes")
        return prior

    def bind(self, skeleton: Skeleton) -> BoundPrior:
        """This prior on ``skeleton`` (CMU topology and bone names; any bone lengths)."""
        return BoundPrior(self, skeleton)


def default_prior_path() -> Path:
    """The shipped prior, ``models/prior_cmu.npz`` beside the package."""
    return Path(__file__).resolve().parents[2] / "models" / "prior_cmu.npz"


def load_default() -> MotionPrior:
    return MotionPrior.load(default_prior_path())


def sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


class BoundPrior:
    """A ``MotionPrior`` on one skeleton: NLL and gradients w.r.t. the skeleton's dofs.

    ``to_coordinates`` / ``from_coordinates`` map features ``(..., F)`` to the decoupled
    coordinates ``u`` ``(..., F)`` (``z`` then the root's 9 features) and back; ``pose_var``
    ``(F,)`` is each coordinate's prior variance (``inf`` for the root's).
    """

    def __init__(self, prior: MotionPrior, skeleton: Skeleton):
        self.prior = prior
        self.skeleton = skeleton
        self.features = FeatureMap.for_skeleton(skeleton, prior.joints)
        P = prior.n_pose
        self.pose = slice(6, 6 + P)
        self.root = np.r_[0:6, 6 + P : 9 + P]
        self.pose_var = np.r_[prior.var, np.full(9, np.inf)]
        self._inverse_var = 1.0 / prior.var
        # The pose precision V diag(1 / var) V^T: one product per call instead of two.
        self._precision = (prior.basis * self._inverse_var) @ prior.basis.T
        self._const = 0.5 * float(np.sum(np.log(2 * np.pi * prior.var)))
        limits = skeleton.limits
        self._limited = np.flatnonzero(np.isfinite(limits).any(axis=1))
        self._low = limits[self._limited, 0]
        self._high = limits[self._limited, 1]

    # ------------------------------------------------------------------ coordinates
    def to_coordinates(self, features: np.ndarray) -> np.ndarray:
        out = np.empty_like(features)
        P = self.prior.n_pose
        out[..., :P] = (features[..., self.pose] - self.prior.mean) @ self.prior.basis
        out[..., P:] = features[..., self.root]
        return out

    def from_coordinates(self, u: np.ndarray) -> np.ndarray:
        out = np.empty_like(u)
        P = self.prior.n_pose
        out[..., self.pose] = u[..., :P] @ self.prior.basis.T + self.prior.mean
        out[..., self.root] = u[..., P:]
        return out

    def accel_var(self, fps: float) -> np.ndarray:
        """``(F,)`` acceleration variance per coordinate at ``fps`` (per frame squared)."""
        return self.prior.accel_var * (REFERENCE_FPS / fps) ** 4

    def feature_accel_var(self, fps: float) -> np.ndarray:
        """``(F,)`` acceleration variance per *feature* at ``fps``: the diagonal of the model's
        acceleration covariance ``V diag(accel_var) V^T`` (pose), the root's own."""
        q = self.accel_var(fps)
        P = self.prior.n_pose
        out = np.empty(self.features.n_features)
        out[self.pose] = (self.prior.basis**2) @ q[:P]
        out[self.root] = q[P:]
        return out

    # ------------------------------------------------------------------ NLL
    def _limit_penalty(self, dofs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        values = dofs[..., self._limited]
        excess = values - np.clip(values, self._low, self._high)
        s2 = self.prior.limit_std**2
        return 0.5 * np.sum(excess**2, axis=-1) / s2, excess / s2

    def pose_nll(self, dofs: np.ndarray, *, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Negative log-likelihood of poses and its gradient w.r.t. the dofs.

        ``pose_nll(dofs)`` with ``dofs`` ``(N, D)`` (or any ``(..., D)``; radians, metres)
        returns ``(nll (N,), grad (N, D))`` (``grad`` None when ``gradient=False``). The NLL is
        the pose Gaussian's (heading, root position and root tilt are free) plus the limit penalty.
        """
        dofs = np.asarray(dofs, dtype=np.float64)
        flat = dofs.reshape(-1, dofs.shape[-1])
        if len(flat) > CHUNK:
            # Chunks that fit in cache are ~2x faster than one large batch.
            parts = [self.pose_nll(flat[i : i + CHUNK], gradient=gradient) for i in range(0, len(flat), CHUNK)]
            nll = np.concatenate([p[0] for p in parts]).reshape(dofs.shape[:-1])
            grad = np.concatenate([p[1] for p in parts]).reshape(dofs.shape) if gradient else None
            return nll, grad
        if gradient:
            feats, blocks = self.features.features_and_jacobian(dofs)
        else:
            feats, blocks = self.features.features(dofs), None
        deviation = feats[..., self.pose] - self.prior.mean
        scaled = deviation @ self._precision
        nll = 0.5 * np.sum(deviation * scaled, axis=-1) + self._const
        penalty, limit_grad = self._limit_penalty(dofs)
        nll = nll + penalty
        if not gradient:
            return nll, None
        grad_features = np.zeros(feats.shape)
        grad_features[..., self.pose] = scaled
        grad = self.features.pullback(grad_features, blocks)
        grad[..., self._limited] += limit_grad
        return nll, grad

    def window_nll(
        self, dofs: np.ndarray, fps: float = REFERENCE_FPS, *, gradient: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """NLL of windows of motion and its gradient w.r.t. the dofs.

        ``window_nll(dofs, fps)`` with ``dofs`` ``(N, W, D)`` returns ``(nll (N,), grad (N, W, D))``:
        the sum over the window's frames of ``pose_nll`` plus the acceleration term of every
        interior frame (``W >= 3`` for one; the root's motion counts there too).
        """
        dofs = np.asarray(dofs, dtype=np.float64)
        if dofs.ndim != 3:
            raise ValueError(f"dofs must have shape (N, W, D), got {dofs.shape}")
        step = max(1, CHUNK // max(dofs.shape[1], 1))
        if len(dofs) > step:
            parts = [self.window_nll(dofs[i : i + step], fps, gradient=gradient) for i in range(0, len(dofs), step)]
            nll = np.concatenate([p[0] for p in parts])
            return nll, (np.concatenate([p[1] for p in parts]) if gradient else None)
        pose, pose_grad = self.pose_nll(dofs, gradient=gradient)
        nll = pose.sum(axis=1)
        if dofs.shape[1] < 3:
            return nll, pose_grad
        if gradient:
            feats, blocks = self.features.features_and_jacobian(dofs)
        else:
            feats, blocks = self.features.features(dofs), None
        u = self.to_coordinates(feats)
        accel = u[:, 2:] - 2 * u[:, 1:-1] + u[:, :-2]
        inverse_q = 1.0 / self.accel_var(fps)
        nll = (
            nll
            + 0.5 * np.sum(accel * accel * inverse_q, axis=(1, 2))
            + 0.5 * (dofs.shape[1] - 2) * float(np.sum(np.log(2 * np.pi / inverse_q)))
        )
        if not gradient:
            return nll, None
        r = accel * inverse_q
        grad_u = np.zeros(u.shape)
        grad_u[:, 2:] += r
        grad_u[:, 1:-1] -= 2 * r
        grad_u[:, :-2] += r
        # u is an orthonormal-plus-identity map of the features: its transpose is the inverse map.
        grad_features = np.zeros(feats.shape)
        P = self.prior.n_pose
        grad_features[..., self.pose] = grad_u[..., :P] @ self.prior.basis.T
        grad_features[..., self.root] = grad_u[..., P:]
        return nll, pose_grad + self.features.pullback(grad_features, blocks)
