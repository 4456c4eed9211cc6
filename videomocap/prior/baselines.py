"""Baseline filters on the dofs, the yardsticks for the denoiser: One-Euro and Butterworth.

Both work per dof column on ``(T, D)`` arrays, after filling missing samples (NaN) by linear
interpolation in time (they have no model to fill with).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfilt, sosfiltfilt

from videomocap.prior.denoiser import _interpolate


def _prepare(dofs: np.ndarray) -> np.ndarray:
    dofs = np.asarray(dofs, dtype=np.float64)
    if dofs.ndim != 2:
        raise ValueError(f"dofs must have shape (T, D), got {dofs.shape}")
    return _interpolate(dofs)


def butterworth(
    dofs: np.ndarray, fps: float, cutoff_hz: float = 6.0, order: int = 4, *, causal: bool = False
) -> np.ndarray:
    """Low-pass Butterworth per dof: zero-phase (``sosfiltfilt``) or ``causal`` (``sosfilt``).

    ``dofs`` ``(T, D)`` at ``fps``; ``cutoff_hz`` is the -3 dB frequency (6 Hz is the
    usual choice for human motion, Winter's biomechanics).
    """
    x = _prepare(dofs)
    sos = butter(order, min(cutoff_hz / (fps / 2), 0.99), output="sos")
    if causal:
        # Start from the first value instead of from zero.
        return sosfilt(sos, x - x[:1], axis=0) + x[:1]
    if len(x) <= 3 * (2 * len(sos) + 1):
        return x
    return sosfiltfilt(sos, x, axis=0)


def one_euro(
    dofs: np.ndarray, fps: float, min_cutoff: float = 1.0, beta: float = 0.3, d_cutoff: float = 1.0
) -> np.ndarray:
    """The One-Euro filter (Casiez, Roussel and Vogel, CHI 2012) per dof, causal.

    ``dofs`` ``(T, D)`` (radians, metres) at ``fps``; the cutoff rises with speed:
    ``f_c = min_cutoff + beta |dx/dt|`` (Hz, speed in units per second).
    """
    x = _prepare(dofs)
    out = np.empty_like(x)
    dt = 1.0 / fps

    def alpha(cutoff: np.ndarray | float) -> np.ndarray | float:
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    prev = x[0].copy()
    deriv = np.zeros(x.shape[1])
    out[0] = prev
    a_d = alpha(d_cutoff)
    for t in range(1, len(x)):
        raw = (x[t] - prev) / dt
        deriv = deriv + a_d * (raw - deriv)
        a = alpha(min_cutoff + beta * np.abs(deriv))
        prev = prev + a * (x[t] - prev)
        out[t] = prev
    return out
