"""The traversability cost network (paper §II-B): per-pillar PointNet -> scatter to a
BEV image -> U-Net -> concatenation with Fourier features of speed -> MLP head ->
per-cell mean and std of the traverse cost; trained with the Gaussian NLL on the
labelled (driven) cells only.

Pillars cross from the Rust core in the dynamic layout (`Pillars`); `collate_pillars`
stacks a batch of sweeps into flat tensors with batch offsets.

Training uses `CostNetwork` (its constructor and state-dict names are the checkpoint
format: keep them stable). One-sweep CPU inference uses `CostNetwork.for_inference()`,
an `InferenceCostNetwork`: the same function with batch norm folded into the weights,
the PointNet's max-pool and the BEV scatter fused into one `scatter_reduce` on flat
cell indices, channels-last convolutions and the head as two matrix products.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from safenav.errors import ConfigError, ShapeError
from safenav.perception.pillars import NUM_FEATURES, Pillars

__all__ = [
    "CostNetwork",
    "CostNetworkConfig",
    "FourierSpeedFeatures",
    "InferenceCostNetwork",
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

    def for_inference(self) -> InferenceCostNetwork:
        """A snapshot of the current weights for fast one-sweep evaluation (the
        network's evaluation-mode function; later weight changes are not seen)."""
        return InferenceCostNetwork(self)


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


def _fold_block(block: nn.Module) -> nn.Module:
    """`_block` (conv, batch norm, ReLU) -> (conv with the batch norm folded in, ReLU)."""
    assert isinstance(block, nn.Sequential) and len(block) == 3
    conv, norm, relu = block
    assert isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d)
    return nn.Sequential(fuse_conv_bn_eval(conv, norm), relu)


class _FoldedUNet(nn.Module):
    """`UNet` in evaluation mode with conv + batch norm folded, channels-last, and each
    decoder merge `conv(cat([up, skip]))` computed as `conv_up(up) + conv_skip(skip)`
    (the conv's input channels split in two): the same sum without the
    channels-last concatenation, an interleaving copy as costly as a third of a conv."""

    def __init__(self, unet: UNet) -> None:
        super().__init__()
        unet = copy.deepcopy(unet).eval()
        self.stride = unet.stride
        self.stem = _fold_block(unet.stem)
        self.down = nn.ModuleList(
            nn.Sequential(*(_fold_block(block) for block in stage.children()))
            for stage in unet.down
        )
        self.up = unet.up
        self.merge_up = nn.ModuleList()
        self.merge_skip = nn.ModuleList()
        for merge in unet.merge:
            folded = next(iter(_fold_block(merge).children()))
            assert isinstance(folded, nn.Conv2d) and folded.bias is not None
            half = folded.in_channels // 2
            up_conv = nn.Conv2d(half, folded.out_channels, 3, padding=1)
            skip_conv = nn.Conv2d(half, folded.out_channels, 3, padding=1, bias=False)
            with torch.no_grad():
                up_conv.weight.copy_(folded.weight[:, :half])
                assert up_conv.bias is not None
                up_conv.bias.copy_(folded.bias)
                skip_conv.weight.copy_(folded.weight[:, half:])
            self.merge_up.append(up_conv)
            self.merge_skip.append(skip_conv)
        self.eval().to(memory_format=torch.channels_last)

    def forward(self, x: Tensor) -> Tensor:
        rows, cols = x.shape[-2:]
        pad_r, pad_c = (-rows) % self.stride, (-cols) % self.stride
        if pad_r or pad_c:
            x = F.pad(x, (0, pad_c, 0, pad_r)).contiguous(memory_format=torch.channels_last)
        skips: list[Tensor] = [self.stem(x)]
        for stage in self.down:
            skips.append(stage(skips[-1]))
        h = skips.pop()
        for up, merge_up, merge_skip in zip(self.up, self.merge_up, self.merge_skip, strict=True):
            h = torch.relu_(merge_up(up(h)).add_(merge_skip(skips.pop())))
        return h[..., :rows, :cols]


class InferenceCostNetwork:
    """Evaluation-only `CostNetwork` for one sweep at a time (`CostNetwork.for_inference`).

    The same function as `CostNetwork.eval()` to float32 rounding (batch norm uses its
    running statistics in both), computed without autograd and with fewer passes:

    - PointNet: `relu(x W'^T + b')` with the batch norm folded into `W', b'`
      (GroupNorm, being per point, is applied as is);
    - max over each pillar's points and the BEV scatter in one `scatter_reduce_`
      ('amax') straight into a `(C, rows * cols)` canvas at each point's flat cell,
      over chunks of points (ReLU output is >= 0, so the zero canvas is a neutral
      start and empty cells stay 0, as in `scatter_to_bev`);
    - the U-Net with conv + batch norm folded, in channels-last format (oneDNN's
      fast layout on CPU);
    - the head as two matrix products on the `(rows * cols, C)` view, the speed's
      Fourier features entering as a bias of the first.

    Calls run under `torch.inference_mode()`; thread counts are the caller's
    (`CostmapPredictor` sets them).
    """

    def __init__(self, network: CostNetwork) -> None:
        network = network.eval()
        self.config = network.config
        with torch.no_grad():
            self._pointnet = self._fold_pointnet(network.pillar_net)
            self._unet = _FoldedUNet(network.unet)
            self._fourier = copy.deepcopy(network.fourier)
        self.load_head(network)
        self.channels = network.pillar_net.channels
        self.last_features: Tensor | None = None

    def load_head(self, network: CostNetwork) -> None:
        """Re-reads only the head (`head_in`, `speed_in`, `head_out`) from `network`:
        after an online adaptation that changed nothing else, much cheaper than a new
        fold of the backbone."""
        with torch.no_grad():
            self._speed_in = network.speed_in.weight.detach().clone()
            self._head_in_weight = network.head_in.weight.detach()[:, :, 0, 0].t().contiguous()
            assert network.head_in.bias is not None and network.head_out.bias is not None
            self._head_in_bias = network.head_in.bias.detach().clone()
            self._head_out_weight = network.head_out.weight.detach()[:, :, 0, 0].t().contiguous()
            self._head_out_bias = network.head_out.bias.detach().clone()

    @staticmethod
    def _fold_pointnet(pillar_net: PillarFeatureNet) -> Callable[[Tensor], Tensor]:
        """`(M, 9)` -> `(C, M)`: channel-major, the layout the scatter is fast in."""
        weight = pillar_net.linear.weight.detach()
        norm = pillar_net.norm
        if isinstance(norm, nn.BatchNorm1d):
            assert norm.running_mean is not None and norm.running_var is not None
            scale = norm.weight.detach() / torch.sqrt(norm.running_var + norm.eps)
            folded = (weight * scale[:, None]).contiguous()
            bias = (norm.bias.detach() - norm.running_mean * scale)[:, None].contiguous()
            return lambda x: torch.relu_(torch.addmm(bias, folded, x.t()))
        linear, group = copy.deepcopy(pillar_net.linear), copy.deepcopy(norm).eval()
        return lambda x: torch.relu_(group(linear(x))).t()

    def pointnet(self, point_features: Tensor) -> Tensor:
        """`(M, 9)` -> per-point features, channel-major `(C, M)` (>= 0)."""
        with torch.inference_mode():
            return self._pointnet(point_features)

    def scatter(
        self, point_features: Tensor, point_cell: Tensor, grid_shape: tuple[int, int]
    ) -> Tensor:
        """Per-point features `(C, M)` at flat cells `(M,)` int64 -> the max per cell
        as a channels-last `(1, C, rows, cols)` image, zeros where no point fell."""
        rows, cols = grid_shape
        with torch.inference_mode():
            canvas = point_features.new_zeros(self.channels, rows * cols)
            self._scatter_max(canvas, point_features, point_cell)
            return self._image(canvas, grid_shape)

    def _scatter_max(self, canvas: Tensor, point_features: Tensor, point_cell: Tensor) -> None:
        # Along the last dim of (C, cells) with a broadcast (C, M) index: ~3.5x faster
        # than along dim 0 of (cells, C), and the index is a view, never materialised.
        index = point_cell[None, :].expand(self.channels, -1)
        canvas.scatter_reduce_(1, index, point_features, reduce="amax", include_self=True)

    def _image(self, canvas: Tensor, grid_shape: tuple[int, int]) -> Tensor:
        rows, cols = grid_shape
        image = canvas.view(1, self.channels, rows, cols)
        return image.contiguous(memory_format=torch.channels_last)

    def bev(self, pillars: Pillars, *, chunk_points: int = 1 << 20) -> Tensor:
        """PointNet and scatter of one pillarised sweep -> the channels-last
        `(1, C, rows, cols)` image, over chunks of `chunk_points` points so that the
        per-point activations `(C, M)` and flat cells `(M,)` int64 never exceed one
        chunk (a 10-million-point sweep would otherwise add 720 MB of them at C = 16)."""
        rows, cols = pillars.grid_shape
        cell_of_pillar = pillars.pillar_coords[:, 0].astype(np.int64) * cols
        cell_of_pillar += pillars.pillar_coords[:, 1]
        features = torch.from_numpy(pillars.point_features)
        with torch.inference_mode():
            canvas = features.new_zeros(self.channels, rows * cols)
            for start in range(0, pillars.num_kept, chunk_points):
                stop = start + chunk_points
                h = self._pointnet(features[start:stop])
                cell = torch.from_numpy(cell_of_pillar[pillars.point_pillar[start:stop]])
                self._scatter_max(canvas, h, cell)
            return self._image(canvas, pillars.grid_shape)

    def unet(self, image: Tensor) -> Tensor:
        """`(1, C, rows, cols)` channels-last -> U-Net features, channels-last."""
        with torch.inference_mode():
            features: Tensor = self._unet(image)
            return features

    def head(self, features: Tensor, speed_mps: float) -> tuple[Tensor, Tensor]:
        """U-Net features `(1, C, rows, cols)` and one speed -> `mu`, `sigma` `(rows, cols)`."""
        rows, cols = features.shape[-2:]
        with torch.inference_mode():
            speed = torch.tensor([float(speed_mps)], dtype=self._speed_in.dtype)
            bias = self._head_in_bias + self._fourier(speed)[0] @ self._speed_in.t()
            # Channels-last: the (1, rows, cols, C) permute is contiguous, a free view.
            cells = features.permute(0, 2, 3, 1).reshape(rows * cols, -1)
            hidden = torch.relu_(torch.addmm(bias, cells, self._head_in_weight))
            raw = torch.addmm(self._head_out_bias, hidden, self._head_out_weight)
            mu = raw[:, 0].reshape(rows, cols)
            sigma = F.softplus(raw[:, 1]).add_(self.config.sigma_min).reshape(rows, cols)
            return mu, sigma

    def __call__(
        self,
        pillars: Pillars,
        speed_mps: float,
        *,
        timings_ms: dict[str, float] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """One pillarised sweep and its speed -> `mu`, `sigma` `(rows, cols)` float32.

        `timings_ms`, when given, receives the milliseconds of each stage
        (`pointnet_scatter`, `unet`, `head`).
        """
        clock = time.perf_counter
        t0 = clock()
        image = self.bev(pillars)
        t1 = clock()
        features = self.unet(image)
        t2 = clock()
        # Kept (a reference, no copy) for online adaptation, which re-reads the
        # features of past sweeps once their cells are labelled (`perception.online`).
        self.last_features = features
        mu, sigma = self.head(features, speed_mps)
        t3 = clock()
        if timings_ms is not None:
            timings_ms.update(
                pointnet_scatter=(t1 - t0) * 1e3, unet=(t2 - t1) * 1e3, head=(t3 - t2) * 1e3
            )
        return mu, sigma
