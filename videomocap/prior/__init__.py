"""Motion prior from CMU mocap: a pose prior, a motion prior, and the denoiser built on them.

Runtime needs numpy and scipy only. ``load_default()`` reads the shipped ``models/prior_cmu.npz``;
``prior.bind(skeleton)`` evaluates it on any CMU-topology skeleton (``pose_nll``,
``window_nll``: NLL and gradient w.r.t. the dofs, batched); ``denoise`` (offline) and
``OnlineDenoiser`` (causal, fixed lag) turn noisy dofs into a plausible clean ``Motion``.
"""

from __future__ import annotations

from videomocap.prior.denoiser import DenoiseSettings, OnlineDenoiser, denoise, denoise_dofs, denoise_online
from videomocap.prior.features import FeatureMap
from videomocap.prior.model import (
    BoundPrior,
    MotionPrior,
    PriorStatistics,
    clip_statistics,
    default_prior_path,
    load_default,
)

__all__ = [
    "BoundPrior",
    "DenoiseSettings",
    "FeatureMap",
    "MotionPrior",
    "OnlineDenoiser",
    "PriorStatistics",
    "clip_statistics",
    "default_prior_path",
    "denoise",
    "denoise_dofs",
    "denoise_online",
    "load_default",
]
