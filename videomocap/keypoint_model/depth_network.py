"""The depth joint network (training side): ShuffleNetV2 blocks + an FPN head at stride 4.

``DepthJointNet()(x)`` with ``x (B, 2, S, S)`` (``videomocap.depth_detection.crop_depth``:
relative depth, person indicator) returns ``(heatmaps (B, J, S/4, S/4)`` logits, ``depth_offsets
(B, J, S/4, S/4))`` in units of ``DEPTH_SCALE_M``); decoded by soft-argmax
(``videomocap.depth_detection.decode_joints``; ``soft_argmax`` here is the same in torch, for the
integral loss of Sun et al., ECCV 2018).
"""

from __future__ import annotations

import torch
from torch import nn

from videomocap.keypoint_model.network import _conv_bn, shuffle_stages


class DepthJointNet(nn.Module):
    """Stem to stride 4, ShuffleNetV2 stages at strides 8/16/32, top-down fusion back to stride 4,
    a 1x1 conv to ``2 * n_joints`` maps (heatmap logits, then depth offsets)."""

    def __init__(
        self,
        n_joints: int = 27,
        widths: tuple[int, ...] = (24, 48, 96, 192),
        repeats: tuple[int, ...] = (3, 4, 2),
        hidden: int = 64,
    ) -> None:
        super().__init__()
        self.n_joints, self.stride = n_joints, 4
        self.stem = nn.Sequential(
            _conv_bn(2, 16, 3, 2), _conv_bn(16, 16, 3, 2, groups=16, relu=False), _conv_bn(16, widths[0], 1)
        )
        self.s8, self.s16, self.s32 = shuffle_stages(widths, repeats)
        self.lat = nn.ModuleList([_conv_bn(c, hidden, 1) for c in widths])
        self.mix = nn.ModuleList(
            [
                nn.Sequential(_conv_bn(hidden, hidden, 3, groups=hidden, relu=False), _conv_bn(hidden, hidden, 1))
                for _ in range(3)
            ]
        )
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.out = nn.Conv2d(hidden, 2 * n_joints, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f4 = self.stem(x)
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        f32 = self.s32(f16)
        p = self.lat[3](f32)
        for feature, lat, mix in zip((f16, f8, f4), (self.lat[2], self.lat[1], self.lat[0]), self.mix, strict=True):
            p = mix(lat(feature) + self.up(p))
        out = self.out(p)
        return out[:, : self.n_joints], out[:, self.n_joints :]


def soft_argmax(logits: torch.Tensor, offsets: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(uv (B, J, 2)`` crop pixels, ``z (B, J)`` offset units``)``: the softmax-weighted mean
    cell (centred as ``decode_joints``) and offset; ``logits, offsets (B, J, h, w)``."""
    b, j, h, w = logits.shape
    p = torch.softmax(logits.reshape(b, j, -1), -1).reshape(b, j, h, w)
    gx = torch.arange(w, dtype=p.dtype) * stride + (stride - 1) / 2
    gy = torch.arange(h, dtype=p.dtype) * stride + (stride - 1) / 2
    u = (p.sum(2) * gx).sum(-1)
    v = (p.sum(3) * gy).sum(-1)
    z = (p * offsets).sum((-1, -2))
    return torch.stack([u, v], -1), z
