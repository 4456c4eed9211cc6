"""The keypoint network: a ShuffleNetV2-1.0 backbone (Ma et al., ECCV 2018; written by hand,
no pretrained weights) and a SimCC head (Li et al., ECCV 2022; RTMPose's layout): per keypoint,
a few stride-32 feature maps flattened and mapped by an MLP to 1D classification logits over
``split`` bins per input pixel, one vector along x and one along y.

``KeypointNet()(x)`` with ``x (B, 3, H, W)`` float RGB in 0..255 (normalised inside, so the
ONNX file takes plain pixels) returns ``(simcc_x (B, K, W*split), simcc_y (B, K, H*split))``.
"""

from __future__ import annotations

import torch
from torch import nn

MEAN = (123.675, 116.28, 103.53)  # ImageNet RGB mean and std, 0..255
STD = (58.395, 57.12, 57.375)


def _channel_shuffle(x: torch.Tensor, groups: int = 2) -> torch.Tensor:
    b, c, h, w = x.shape
    return x.view(b, groups, c // groups, h, w).transpose(1, 2).reshape(b, c, h, w)


def _conv_bn(cin: int, cout: int, k: int, stride: int = 1, groups: int = 1, relu: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False), nn.BatchNorm2d(cout)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class ShuffleBlock(nn.Module):
    """ShuffleNetV2 unit: stride 1 splits the channels and transforms one half; stride 2
    transforms both halves (one through a depthwise stride-2 branch) and doubles the width."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.stride = stride
        half = cout // 2
        if stride == 2:
            self.branch1 = nn.Sequential(_conv_bn(cin, cin, 3, 2, groups=cin, relu=False), _conv_bn(cin, half, 1))
            inner = cin
        else:
            self.branch1 = None
            inner = half
        self.branch2 = nn.Sequential(_conv_bn(inner, half, 1), _conv_bn(half, half, 3, stride, groups=half, relu=False),
                                     _conv_bn(half, half, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.branch1 is None:
            a, b = x.chunk(2, dim=1)
            out = torch.cat([a, self.branch2(b)], dim=1)
        else:
            out = torch.cat([self.branch1(x), self.branch2(x)], dim=1)
        return _channel_shuffle(out)


def shuffle_stages(widths: tuple[int, ...], repeats: tuple[int, ...]) -> list[nn.Sequential]:
    """ShuffleNetV2 stages after the stem (``widths[0]`` channels in): stage k halves the
    resolution to ``widths[k + 1]`` channels, then ``repeats[k] - 1`` stride-1 units."""
    stages, cin = [], widths[0]
    for cout, n in zip(widths[1:], repeats, strict=True):
        stages.append(nn.Sequential(ShuffleBlock(cin, cout, 2), *[ShuffleBlock(cout, cout, 1) for _ in range(n - 1)]))
        cin = cout
    return stages


class GrowBlock(nn.Module):
    """An inverted residual (MobileNetV2: 1x1 expand, 3x3 depthwise, 1x1 project) added to a
    trained network to give it capacity: the projection's BatchNorm starts with a zero scale, so
    the block starts as the identity and a grown network predicts exactly what the network it
    was grown from did (Net2Net's function-preserving growth, Chen et al., ICLR 2016)."""

    def __init__(self, channels: int, expand: int = 4) -> None:
        super().__init__()
        inner = channels * expand
        self.body = nn.Sequential(_conv_bn(channels, inner, 1), _conv_bn(inner, inner, 3, groups=inner),
                                  _conv_bn(inner, channels, 1, relu=False))
        nn.init.zeros_(self.body[-1][1].weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class KeypointNet(nn.Module):
    """ShuffleNetV2 + SimCC for ``n_keypoints`` at input ``(height, width)`` pixels."""

    def __init__(self, n_keypoints: int = 24, height: int = 256, width: int = 192, split: float = 2.0,
                 widths: tuple[int, ...] = (24, 116, 232, 464), repeats: tuple[int, ...] = (4, 8, 4),
                 maps_per_keypoint: int = 4, hidden: int = 256) -> None:
        super().__init__()
        self.n_keypoints, self.height, self.width, self.split = n_keypoints, height, width, split
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        self.stem = nn.Sequential(_conv_bn(3, widths[0], 3, 2), nn.MaxPool2d(3, 2, 1))
        self.stages = nn.Sequential(*shuffle_stages(widths, repeats))
        cin = widths[-1]
        self.maps_per_keypoint = maps_per_keypoint
        self.to_maps = nn.Conv2d(cin, n_keypoints * maps_per_keypoint, 5, 1, 2)
        cells = ((height + 31) // 32) * ((width + 31) // 32) * maps_per_keypoint
        self.mlp = nn.Sequential(nn.Linear(cells, hidden), nn.LayerNorm(hidden), nn.GELU(), nn.Linear(hidden, hidden),
                                 nn.GELU())
        self.to_x = nn.Linear(hidden, int(width * split))
        self.to_y = nn.Linear(hidden, int(height * split))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (x - self.mean) / self.std
        f = self.stages(self.stem(x))
        maps = self.to_maps(f)  # (B, K*m, h, w)
        b = maps.shape[0]
        tokens = self.mlp(maps.reshape(b, self.n_keypoints, -1))
        return self.to_x(tokens), self.to_y(tokens)


def simcc_targets(points: torch.Tensor, width: int, height: int, split: float, sigma: tuple[float, float]
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian 1D labels (normalised to sum 1) for input-pixel ``points (B, K, 2)``:
    ``(B, K, width*split)`` and ``(B, K, height*split)``; ``sigma`` in bins (x, y)."""
    bx = torch.arange(int(width * split), dtype=points.dtype)
    by = torch.arange(int(height * split), dtype=points.dtype)
    tx = torch.exp(-0.5 * ((bx - points[..., :1] * split) / sigma[0]) ** 2)
    ty = torch.exp(-0.5 * ((by - points[..., 1:2] * split) / sigma[1]) ** 2)
    return tx / tx.sum(-1, keepdim=True).clamp_min(1e-12), ty / ty.sum(-1, keepdim=True).clamp_min(1e-12)


def simcc_loss(logits_x: torch.Tensor, logits_y: torch.Tensor, target_x: torch.Tensor, target_y: torch.Tensor,
               ) -> torch.Tensor:
    """Soft-label cross entropy per keypoint ``(B, K)`` (KL to the Gaussian labels up to a
    constant), summed over x and y."""
    return -(target_x * torch.log_softmax(logits_x, -1)).sum(-1) - (target_y * torch.log_softmax(logits_y, -1)).sum(-1)


class HeatmapNet(nn.Module):
    """ShuffleNetV2 + a light FPN-style head -> one heatmap per keypoint at stride 8 (or 4).

    ``HeatmapNet()(x)`` with ``x (B, 3, H, W)`` RGB 0..255 returns logits ``(B, K, H/s, W/s)``;
    trained with a spatial softmax against Gaussian targets (``heatmap_loss``). Convolutions
    are translation-equivariant, so the head needs no learned map from features to positions
    (SimCC's fully connected layers): it learns faster from little data.

    ``stride=4`` adds a refinement at stride 4: the stride-8 logits upsampled bilinearly (cell
    centres kept: ``align_corners=False``) plus a residual from the stem's stride-4 features and
    a reduced copy of the stride-8 features. The residual's last convolution starts at zero, so a
    stride-4 network loaded with a stride-8 network's weights (``load_stride8``) starts out
    predicting exactly the upsampled stride-8 heatmaps, and training only has to learn the finer
    detail (two hips or shoulders a few stride-8 cells apart pull into one blob at stride 8).
    """

    def __init__(self, n_keypoints: int = 24, height: int = 160, width: int = 128,
                 widths: tuple[int, ...] = (24, 48, 96, 192), repeats: tuple[int, ...] = (4, 8, 4),
                 hidden: int = 96, stride: int = 8, fine: int = 32, grow: tuple[int, int, int] = (0, 0, 0)
                 ) -> None:
        super().__init__()
        if stride not in (4, 8):
            raise ValueError(f"heatmap stride must be 4 or 8, got {stride}")
        self.n_keypoints, self.height, self.width, self.stride = n_keypoints, height, width, stride
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        self.stem = nn.Sequential(_conv_bn(3, widths[0], 3, 2), nn.MaxPool2d(3, 2, 1))
        self.s8, self.s16, self.s32 = shuffle_stages(widths, repeats)
        self.grow = tuple(int(n) for n in grow)
        if len(self.grow) != 3:
            raise ValueError(f"grow needs a block count for each of strides 8, 16 and 32, got {grow}")
        for stage, width, n in zip((self.s8, self.s16, self.s32), widths[1:], self.grow, strict=True):
            stage.extend(GrowBlock(width) for _ in range(n))  # after the stage's ShuffleNet units
        self.lat32 = _conv_bn(widths[3], hidden, 1)
        self.lat16 = _conv_bn(widths[2], hidden, 1)
        self.lat8 = _conv_bn(widths[1], hidden, 1)
        self.mix16 = nn.Sequential(_conv_bn(hidden, hidden, 3, groups=hidden, relu=False), _conv_bn(hidden, hidden, 1))
        self.mix8 = nn.Sequential(_conv_bn(hidden, hidden, 5, groups=hidden, relu=False), _conv_bn(hidden, hidden, 1),
                                  _conv_bn(hidden, hidden, 3, groups=hidden, relu=False), _conv_bn(hidden, hidden, 1))
        self.out = nn.Conv2d(hidden, n_keypoints, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        if stride == 4:
            self.reduce8 = _conv_bn(hidden, fine, 1, relu=False)
            self.lat4 = _conv_bn(widths[0], fine, 1, relu=False)
            self.mix4 = nn.Sequential(nn.ReLU(), _conv_bn(fine, fine, 5, groups=fine, relu=False),
                                      _conv_bn(fine, fine, 1))
            self.out4 = nn.Conv2d(fine, n_keypoints, 1)
            nn.init.zeros_(self.out4.weight)
            nn.init.zeros_(self.out4.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = (x - self.mean) / self.std
        f4 = self.stem(x)
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        f32 = self.s32(f16)
        p16 = self.mix16(self.lat16(f16) + self.up(self.lat32(f32)))
        p8 = self.mix8(self.lat8(f8) + self.up(p16))
        logits8 = self.out(p8)
        if self.stride == 8:
            return logits8
        up = nn.functional.interpolate  # bilinear, align_corners=False: cell centres map onto cell centres
        coarse = up(logits8, scale_factor=2, mode="bilinear", align_corners=False)
        g = self.lat4(f4) + up(self.reduce8(p8), scale_factor=2, mode="bilinear", align_corners=False)
        return coarse + self.out4(self.mix4(g))

    def load_stride8(self, state: dict) -> list[str]:
        """Load a stride-8 network's ``state_dict`` into this one; the stride-4 refinement keeps
        its initialisation (which adds nothing). Returns the names of the parameters that were
        not in ``state``."""
        missing, unexpected = self.load_state_dict(state, strict=False)
        if unexpected or any(not name.startswith(("reduce8.", "lat4.", "mix4.", "out4.")) for name in missing):
            raise ValueError(f"not a stride-8 HeatmapNet state: missing {missing}, unexpected {unexpected}")
        return list(missing)

    def load_grown(self, state: dict) -> list[str]:
        """Load the ``state_dict`` of the same network with fewer ``GrowBlock``s; the new blocks
        keep their initialisation (the identity). Returns the names of the new parameters."""
        own = self.state_dict()
        misfits = sorted(k for k, v in state.items() if k in own and own[k].shape != v.shape)
        if misfits:
            raise ValueError(f"not a smaller version of this HeatmapNet: other shapes for {misfits[:5]}")
        missing, unexpected = self.load_state_dict(state, strict=False)
        grown = {f"{prefix}.{key}" for prefix, module in self.named_modules() if isinstance(module, GrowBlock)
                 for key in module.state_dict()}
        new = [name for name in missing if name in grown]
        if unexpected or len(new) != len(missing):
            raise ValueError(f"not a smaller version of this HeatmapNet: missing {sorted(set(missing) - set(new))}, "
                             f"unexpected {unexpected}")
        return new


def heatmap_targets(points: torch.Tensor, height: int, width: int, stride: int, sigma: float) -> torch.Tensor:
    """Gaussian targets ``(B, K, height/stride, width/stride)`` (each summing to 1) for input
    pixels ``points (B, K, 2)``; cell (i, j) is centred on input pixel
    ``(stride * j + (stride - 1) / 2, stride * i + (stride - 1) / 2)``; ``sigma`` in cells."""
    h, w = height // stride, width // stride
    cx = (points[..., 0] - (stride - 1) / 2) / stride
    cy = (points[..., 1] - (stride - 1) / 2) / stride
    gx = torch.exp(-0.5 * ((torch.arange(w, dtype=points.dtype) - cx[..., None]) / sigma) ** 2)
    gy = torch.exp(-0.5 * ((torch.arange(h, dtype=points.dtype) - cy[..., None]) / sigma) ** 2)
    t = gy[..., :, None] * gx[..., None, :]
    return t / t.sum((-1, -2), keepdim=True).clamp_min(1e-12)


def heatmap_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Soft-label cross entropy of the spatial softmax, per keypoint ``(B, K)``."""
    b, k = logits.shape[:2]
    logp = torch.log_softmax(logits.reshape(b, k, -1), -1)
    return -(target.reshape(b, k, -1) * logp).sum(-1)


def build_model(config: dict) -> nn.Module:
    """The network a training run's ``config`` (its arguments: ``widths``, ``head``, ``height``,
    ``width``, ``hidden``, ``stride``, ``grow``) describes; the trainer and the exporter both build it here."""
    widths = tuple(int(w) for w in str(config["widths"]).split(","))
    net = HeatmapNet if config.get("head", "simcc") == "heatmap" else KeypointNet
    if net is HeatmapNet:
        return net(height=int(config["height"]), width=int(config["width"]), widths=widths,
                   hidden=int(config["hidden"]), stride=int(config.get("stride") or 8),
                   grow=tuple(int(n) for n in str(config.get("grow") or "0,0,0").split(",")))
    return net(height=int(config["height"]), width=int(config["width"]), widths=widths, hidden=int(config["hidden"]))
