"""The traversability cost network (paper §II-B): per-pillar PointNet -> scatter to a
BEV image -> U-Net -> concatenation with Fourier features of speed -> MLP head ->
per-cell mean and std of the traverse cost; trained with the Gaussian NLL on the
labelled (driven) cells only.

Pillars cross from the Rust core in the dynamic layout (`Pillars`); `collate_pillars`
stacks a batch of sweeps into flat tensors with batch offsets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from safenav.errors import ConfigError, ShapeError
from safenav.perception.pillars import NUM_FEATURES, Pillars

__all__ = [
    "CostNetwork",
    "CostNetworkConfig",
    "FourierSpeedFeatures",
    "PillarBatch",
    "PillarFeatureNet",
    "UNet",
    "collate_pillars",
    "gaussian_nll",
    "scatter_to_bev",
]


@dataclass(frozen=True)
class PillarBatch:
    """A batch of pillarised sweeps as flat tensors.

    Attributes:
        point_features: `(M, 9)` float32, all sweeps' kept points.
        point_pillar: `(M,)` int64 index into the batch's pillars.
        pillar_cell: `(P,)` int64 flat BEV index `b * rows * cols + row * cols + col`.
        batch_size, grid_shape: `B` and `(rows, cols)`.
    """

    point_features: Tensor
    point_pillar: Tensor
    pillar_cell: Tensor
    batch_size: int
    grid_shape: tuple[int, int]

    @property
    def num_pillars(self) -> int:
        return int(self.pillar_cell.shape[0])

    def to(self, device: torch.device | str) -> PillarBatch:
        return PillarBatch(
            self.point_features.to(device),
            self.point_pillar.to(device),
            self.pillar_cell.to(device),
            self.batch_size,
            self.grid_shape,
        )


def collate_pillars(sweeps: Sequence[Pillars]) -> PillarBatch:
    """Stacks sweeps pillarised on one grid into a `PillarBatch`."""
    if not sweeps:
        raise ShapeError("sweeps: expected at least one Pillars")
    grid = sweeps[0].grid_shape
    if any(s.grid_shape != grid for s in sweeps):
        raise ShapeError(
            f"sweeps: expected one grid shape, got {sorted({s.grid_shape for s in sweeps})}"
        )
    rows, cols = grid
    features, point_pillar, pillar_cell = [], [], []
    pillar_offset = 0
    for b, s in enumerate(sweeps):
        features.append(torch.from_numpy(s.point_features))
        point_pillar.append(torch.from_numpy(s.point_pillar.astype("int64")) + pillar_offset)
        coords = torch.from_numpy(s.pillar_coords.astype("int64"))
        pillar_cell.append(b * rows * cols + coords[:, 0] * cols + coords[:, 1])
        pillar_offset += s.num_pillars
    return PillarBatch(
        torch.cat(features).reshape(-1, NUM_FEATURES),
        torch.cat(point_pillar),
        torch.cat(pillar_cell),
        len(sweeps),
        grid,
    )


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm1d(channels)
    if kind == "group":
        return nn.GroupNorm(min(8, channels), channels)
    raise ConfigError(f"norm: expected 'batch' or 'group', got {kind!r}")


class PillarFeatureNet(nn.Module):
    """PointNet per pillar: Linear (no bias) + norm + ReLU on each point, max over the
    pillar's points (`scatter_reduce` 'amax' on the dynamic layout)."""

    def __init__(self, channels: int, *, norm: str = "batch") -> None:
        super().__init__()
        self.channels = channels
        self.linear = nn.Linear(NUM_FEATURES, channels, bias=False)
        self.norm = _norm(norm, channels)

    def forward(self, point_features: Tensor, point_pillar: Tensor, num_pillars: int) -> Tensor:
        """`(M, 9)`, `(M,)` -> `(num_pillars, channels)`."""
        h = F.relu(self.norm(self.linear(point_features)))
        # ReLU output is >= 0 and every pillar has a point: zeros are a neutral start.
        out = h.new_zeros(num_pillars, self.channels)
        index = point_pillar.unsqueeze(1).expand(-1, self.channels)
        return out.scatter_reduce(0, index, h, reduce="amax", include_self=False)


def scatter_to_bev(
    pillar_features: Tensor, pillar_cell: Tensor, *, batch_size: int, grid_shape: tuple[int, int]
) -> Tensor:
    """`(P, C)` features at flat cells `(P,)` -> `(B, C, rows, cols)`, zeros elsewhere."""
    rows, cols = grid_shape
    channels = pillar_features.shape[1]
    canvas = pillar_features.new_zeros(batch_size * rows * cols, channels)
    canvas = canvas.index_copy(0, pillar_cell, pillar_features)
    return canvas.reshape(batch_size, rows, cols, channels).permute(0, 3, 1, 2)


def _block(c_in: int, c_out: int, *, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    """A small U-Net: `depth` stride-2 encoder stages doubling the channels, a decoder
    of transposed convolutions with skip connections back to full resolution."""

    def __init__(self, channels: int, *, depth: int = 2) -> None:
        super().__init__()
        self.stem = _block(channels, channels)
        widths = [channels * 2**i for i in range(depth + 1)]
        self.down = nn.ModuleList(
            nn.Sequential(
                _block(widths[i], widths[i + 1], stride=2), _block(widths[i + 1], widths[i + 1])
            )
            for i in range(depth)
        )
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(widths[i + 1], widths[i], 2, stride=2)
            for i in reversed(range(depth))
        )
        self.merge = nn.ModuleList(_block(2 * widths[i], widths[i]) for i in reversed(range(depth)))
        self.stride = 2**depth

    def forward(self, x: Tensor) -> Tensor:
        rows, cols = x.shape[-2:]
        pad_r, pad_c = (-rows) % self.stride, (-cols) % self.stride
        x = F.pad(x, (0, pad_c, 0, pad_r))
        skips: list[Tensor] = [self.stem(x)]
        for stage in self.down:
            skips.append(stage(skips[-1]))
        h = skips.pop()
        for up, merge in zip(self.up, self.merge, strict=True):
            h = merge(torch.cat([up(h), skips.pop()], dim=1))
        return h[..., :rows, :cols]


class FourierSpeedFeatures(nn.Module):
    """Fourier features of speed (Tancik et al. 2020, as in Castro et al. 2022):
    `v = clamp(speed / max_speed, 0, 1)`, `[cos 2 pi B v, sin 2 pi B v]` with
    `B ~ N(0, 1) * scale` drawn once from `seed` and stored as a buffer (so it is in
    the state dict and a checkpoint reproduces it)."""

    frequencies: Tensor

    def __init__(
        self,
        num_frequencies: int = 16,
        *,
        scale: float = 10.0,
        max_speed_mps: float = 20.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        generator = torch.Generator().manual_seed(seed)
        self.register_buffer(
            "frequencies", torch.randn(num_frequencies, generator=generator) * scale
        )
        self.max_speed_mps = max_speed_mps

    @property
    def dim(self) -> int:
        return 2 * int(self.frequencies.shape[0])

    def forward(self, speed_mps: Tensor) -> Tensor:
        """`(B,)` -> `(B, 2 * num_frequencies)`."""
        v = (speed_mps / self.max_speed_mps).clamp(0.0, 1.0)
        angle = 2 * math.pi * v[:, None] * self.frequencies[None, :]
        return torch.cat([torch.cos(angle), torch.sin(angle)], dim=1)


@dataclass(frozen=True)
class CostNetworkConfig:
    pillar_channels: int = 16
    unet_depth: int = 2
    num_frequencies: int = 16
    fourier_scale: float = 10.0
    head_channels: int = 32
    sigma_min: float = 1e-3
    norm: str = "batch"
    seed: int = 0


class CostNetwork(nn.Module):
    """Sweep (as a `PillarBatch`) and speed -> per-cell `mu`, `sigma` `(B, rows, cols)`.

    The head is two 1x1 convolutions on `[U-Net features, Fourier(speed)]`; the
    speed features are constant over the map, so their part of the first 1x1
    convolution is computed once per sample as a bias (`speed_in`) rather than
    broadcast to every cell and concatenated: the same function, without a
    `(B, 2F, rows, cols)` tensor. `sigma = softplus(raw) + sigma_min`.
    """

    def __init__(self, config: CostNetworkConfig | None = None) -> None:
        super().__init__()
        self.config = config = CostNetworkConfig() if config is None else config
        c = config.pillar_channels
        self.pillar_net = PillarFeatureNet(c, norm=config.norm)
        self.unet = UNet(c, depth=config.unet_depth)
        self.fourier = FourierSpeedFeatures(
            config.num_frequencies, scale=config.fourier_scale, seed=config.seed
        )
        self.head_in = nn.Conv2d(c, config.head_channels, 1)
        self.speed_in = nn.Linear(self.fourier.dim, config.head_channels, bias=False)
        self.head_out = nn.Conv2d(config.head_channels, 2, 1)

    def bev(self, batch: PillarBatch) -> Tensor:
        """The scattered pillar features `(B, C, rows, cols)`."""
        pillars = self.pillar_net(batch.point_features, batch.point_pillar, batch.num_pillars)
        return scatter_to_bev(
            pillars, batch.pillar_cell, batch_size=batch.batch_size, grid_shape=batch.grid_shape
        )

    def head(self, features: Tensor, speed_mps: Tensor) -> tuple[Tensor, Tensor]:
        speed_bias = self.speed_in(self.fourier(speed_mps))[:, :, None, None]
        raw = self.head_out(F.relu(self.head_in(features) + speed_bias))
        mu = raw[:, 0]
        sigma = F.softplus(raw[:, 1]) + self.config.sigma_min
        return mu, sigma

    def forward(self, batch: PillarBatch, speed_mps: Tensor) -> tuple[Tensor, Tensor]:
        if speed_mps.shape != (batch.batch_size,):
            raise ShapeError(
                f"speed_mps: expected shape ({batch.batch_size},), got {tuple(speed_mps.shape)}"
            )
        return self.head(self.unet(self.bev(batch)), speed_mps)


def gaussian_nll(mu: Tensor, sigma: Tensor, cost: Tensor) -> Tensor:
    """Mean Gaussian NLL over the labelled cells (finite `cost`; NaN = unlabelled):
    `0.5 * (log sigma^2 + (mu - c)^2 / sigma^2)` (without the constant `0.5 log 2 pi`).

    The paper prints eq. 3 as `0.5 (log sigma + (mu - c)^2 / sigma)`, which is this
    loss with its `sigma` read as the variance; with `sigma` a standard deviation the
    printed form would be minimised at `sigma = (mu - c)^2` rather than `|mu - c|`.
    Unlabelled cells get no gradient. Returns 0 (with a graph) when nothing is labelled.
    """
    if not (mu.shape == sigma.shape == cost.shape):
        raise ShapeError(
            f"mu/sigma/cost: expected one shape, got {tuple(mu.shape)}, "
            f"{tuple(sigma.shape)}, {tuple(cost.shape)}"
        )
    labelled = torch.isfinite(cost)
    if not bool(labelled.any()):
        return (mu * 0.0).sum() + (sigma * 0.0).sum()
    m, s, c = mu[labelled], sigma[labelled], cost[labelled]
    variance = s * s
    return (0.5 * (torch.log(variance) + (m - c) ** 2 / variance)).mean()
