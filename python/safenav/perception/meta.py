"""Meta-learned online adaptation of the cost network (paper §II-B.3, Algorithm 1, eq. 4).

Tasks are time-ordered segments of one recorded drive. A task at time `t` holds the
support sweeps `tau(t-M, t)`: the last `support_sweeps` sweeps whose labels are all
known by `t` (sweep time + the dataset's label horizon <= `t`, so no support label
comes from driving after `t`, what a vehicle has at run time), and the query sweeps
`tau(t, t+K)`: the `query_sweeps` sweeps from `t` on. The inner loop takes
`steps` (N_A) gradient steps of rate `learning_rate` (alpha) on the Gaussian NLL of the
support cells; the outer loss is the NLL of the query cells under the adapted
parameters, averaged over the tasks of a batch, minimised by Adam at rate beta.

What adapts: the head (`head_in`, `speed_in`, `head_out`, 1 x 1 convolutions on the
U-Net features and the speed's Fourier features; `ADAPTED_PARAMETERS`). The outer loop
trains every parameter, so the backbone learns features that a few head steps can
re-map (the "almost no inner loop" form of MAML, Raghu et al. 2020). This is what makes
one adaptation cheap enough to run beside the controller: the U-Net features of a
sweep are computed once (the predictor computes them anyway), the inner loop sees
only the labelled cells' `(C,)` feature vectors, and an adaptation is a few small
matrix products per step. Adapting the whole U-Net online would cost a backbone
forward and backward per support sweep and step.

The inner loop is a pure function of the head's parameters (`torch.func.functional_call`
on `CellHead`, `torch.func.grad`), batched over tasks with `torch.func.vmap` (support
and query cells padded per task, with masks). Second order by default: the outer
gradient flows through the inner gradients; `first_order=True` detaches them (FOMAML).
BatchNorm never runs under `vmap` (the head has none); the backbone runs once per batch
in training mode outside it.

Run-time adaptation (`CostAdapter`): `adapt(supports)` always starts from the
meta-parameters (nothing compounds across calls) and returns the adapted head
parameters; `apply(params)` writes them into the predictor's network (its fast
inference copy is rebuilt on the next predict); `reset()` restores the meta-parameters.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.func import functional_call, grad, vmap
from tqdm.auto import tqdm

from safenav.errors import ConfigError, InvalidValueError, ShapeError
from safenav.io import load_safetensors
from safenav.perception.dataset import CostDatasetSample
from safenav.perception.network import CostNetwork, CostNetworkConfig, collate_pillars
from safenav.perception.pillars import PillarConfig, pillarize
from safenav.perception.predictor import FORMAT_VERSION, KIND, CostmapPredictor

__all__ = [
    "ADAPTED_PARAMETERS",
    "CellHead",
    "CostAdapter",
    "InnerLoopConfig",
    "MetaTask",
    "MetaTrainingConfig",
    "MetaTrainingResult",
    "SupportSet",
    "adapt",
    "build_tasks",
    "head_parameters",
    "inner_loop",
    "masked_nll",
    "meta_train_cost_model",
    "read_inner_loop_config",
    "support_from_features",
    "sweep_features",
]

ADAPTED_PARAMETERS: tuple[str, ...] = (
    "head_in.weight",
    "head_in.bias",
    "speed_in.weight",
    "head_out.weight",
    "head_out.bias",
)
"""The `CostNetwork` state-dict names the inner loop adapts (module docs)."""

Params = dict[str, Tensor]


@dataclass(frozen=True, kw_only=True)
class InnerLoopConfig:
    """The inner loop (Algorithm 1) and the task shape.

    Attributes:
        steps: N_A, inner gradient steps.
        learning_rate: alpha, the inner step size.
        support_sweeps: M, past sweeps adapted on.
        query_sweeps: K, next sweeps the outer loss is taken on.
    """

    steps: int = 5
    learning_rate: float = 0.01
    support_sweeps: int = 4
    query_sweeps: int = 4

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ConfigError(f"steps: must be >= 0, got {self.steps}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate >= 0):
            raise ConfigError(f"learning_rate: must be finite and >= 0, got {self.learning_rate}")
        if self.support_sweeps < 1 or self.query_sweeps < 1:
            raise ConfigError(
                "support_sweeps/query_sweeps: must be >= 1, got "
                f"{self.support_sweeps}/{self.query_sweeps}"
            )


class CellHead(nn.Module):
    """The `CostNetwork` head applied to cells, not images: `(N, C)` U-Net features and
    `(N,)` speeds -> `mu`, `sigma` `(N,)`. It holds the network's own head modules, so
    its parameter names are the state dict's (`ADAPTED_PARAMETERS`) and
    `functional_call` can swap them."""

    def __init__(self, network: CostNetwork) -> None:
        super().__init__()
        self.head_in = network.head_in
        self.speed_in = network.speed_in
        self.head_out = network.head_out
        self.fourier = network.fourier
        self.sigma_min = network.config.sigma_min

    def forward(self, features: Tensor, speed_mps: Tensor) -> tuple[Tensor, Tensor]:
        hidden = F.linear(features, self.head_in.weight.flatten(1), self.head_in.bias)
        hidden = F.relu(hidden + F.linear(self.fourier(speed_mps), self.speed_in.weight))
        raw = F.linear(hidden, self.head_out.weight.flatten(1), self.head_out.bias)
        return raw[..., 0], F.softplus(raw[..., 1]) + self.sigma_min


def head_parameters(network: CostNetwork, *, detach: bool = True) -> Params:
    """The adapted parameters of `network` by state-dict name (detached clones by
    default; the live parameters with `detach=False`, for the outer loop)."""
    named = dict(network.named_parameters())
    if detach:
        return {k: named[k].detach().clone() for k in ADAPTED_PARAMETERS}
    return {k: named[k] for k in ADAPTED_PARAMETERS}


def masked_nll(mu: Tensor, sigma: Tensor, cost: Tensor, mask: Tensor) -> Tensor:
    """The Gaussian NLL of `network.gaussian_nll` averaged over the cells where `mask`
    is 1 (shapes `(N,)`; padded cells carry mask 0 and any finite cost). 0 with no
    cell. A fixed-shape form that `vmap` can batch."""
    variance = sigma * sigma
    per_cell = 0.5 * (torch.log(variance) + (mu - cost) ** 2 / variance)
    return (per_cell * mask).sum() / mask.sum().clamp(min=1.0)


def inner_loop(
    head: CellHead,
    params: Mapping[str, Tensor],
    features: Tensor,
    speed_mps: Tensor,
    cost: Tensor,
    mask: Tensor,
    *,
    steps: int,
    learning_rate: float,
    first_order: bool = False,
) -> Params:
    """N_A steps `theta' <- theta' - alpha grad L(support, theta')` from `params`.

    `features` `(N, C)`, `speed_mps`, `cost`, `mask` `(N,)`: the support cells (mask 0
    on padding). Differentiable in `params` (second order) unless `first_order`, which
    detaches each inner gradient. Works under `vmap` over a leading task axis.
    """

    def loss(p: Params) -> Tensor:
        mu, sigma = functional_call(head, p, (features, speed_mps))
        return masked_nll(mu, sigma, cost, mask)

    adapted = dict(params)
    step_grad = grad(loss)
    for _ in range(steps):
        grads = step_grad(adapted)
        adapted = {
            k: v - learning_rate * (grads[k].detach() if first_order else grads[k])
            for k, v in adapted.items()
        }
    return adapted


# --- support sets ---------------------------------------------------------------------


@dataclass(frozen=True)
class SupportSet:
    """Self-labelled cells to adapt on: `features` `(N, C)` float32 U-Net features of
    the cells, `speed_mps` `(N,)` the speed of the sweep each came from, `cost` `(N,)`
    their IMU traverse-cost labels."""

    features: Tensor
    speed_mps: Tensor
    cost: Tensor

    def __post_init__(self) -> None:
        n = self.features.shape[0]
        if self.features.ndim != 2 or self.speed_mps.shape != (n,) or self.cost.shape != (n,):
            raise ShapeError(
                "SupportSet: expected features (N, C), speed_mps (N,), cost (N,); got "
                f"{tuple(self.features.shape)}, {tuple(self.speed_mps.shape)}, "
                f"{tuple(self.cost.shape)}"
            )

    @property
    def num_cells(self) -> int:
        return int(self.features.shape[0])

    @staticmethod
    def concat(sets: Sequence[SupportSet]) -> SupportSet:
        if not sets:
            raise ShapeError("sets: expected at least one SupportSet")
        return SupportSet(
            torch.cat([s.features for s in sets]),
            torch.cat([s.speed_mps for s in sets]),
            torch.cat([s.cost for s in sets]),
        )


def support_from_features(features: Tensor, label_cost: Any, *, speed_mps: float) -> SupportSet:
    """The labelled cells of one sweep: `features` `(C, rows, cols)` (or `(1, C, rows,
    cols)`, any memory format) and `label_cost` `(rows, cols)` (NaN = unlabelled) ->
    a `SupportSet` of its finite cells."""
    if features.ndim == 4 and features.shape[0] == 1:
        features = features[0]
    cost = torch.as_tensor(np.asarray(label_cost, dtype=np.float32))
    if features.ndim != 3 or tuple(features.shape[1:]) != tuple(cost.shape):
        raise ShapeError(
            f"features/label_cost: expected (C, rows, cols) and (rows, cols), got "
            f"{tuple(features.shape)} and {tuple(cost.shape)}"
        )
    labelled = torch.isfinite(cost)
    cells = features.permute(1, 2, 0)[labelled]
    return SupportSet(
        cells.detach().float().contiguous(),
        torch.full((cells.shape[0],), float(speed_mps)),
        cost[labelled],
    )


def sweep_features(predictor: CostmapPredictor, points: Any) -> Tensor:
    """The U-Net features `(C, rows, cols)` of one sweep `(N, 4)` under the predictor's
    current weights (its fast inference network: the features `predict` computes)."""
    config = predictor.pillar_config
    pillars = pillarize(np.asarray(points, dtype=np.float32), **config.as_kwargs())
    inference = predictor.inference_network()
    if pillars.num_pillars == 0:
        rows, cols = config.grid_shape
        return torch.zeros(inference.channels, rows, cols)
    return inference.unet(inference.bev(pillars))[0].contiguous()


def adapt(
    model: CostmapPredictor | CostNetwork,
    support: SupportSet | Sequence[SupportSet],
    *,
    steps: int,
    learning_rate: float,
    params: Mapping[str, Tensor] | None = None,
) -> Params:
    """One adaptation (first order, no graph): `steps` inner steps at `learning_rate`
    on the support cells, from `params` (default: the network's current head
    parameters). Returns the adapted head parameters by state-dict name; the network
    is not changed (`CostAdapter.apply` writes them)."""
    network = model.network if isinstance(model, CostmapPredictor) else model
    if not isinstance(network, CostNetwork):
        raise ConfigError(f"model: expected a CostmapPredictor or CostNetwork, got {type(model)}")
    merged = support if isinstance(support, SupportSet) else SupportSet.concat(list(support))
    start = (
        head_parameters(network) if params is None else {k: v.detach() for k, v in params.items()}
    )
    if merged.num_cells == 0 or steps == 0:
        return start
    head = CellHead(network)
    mask = torch.ones(merged.num_cells)
    adapted = inner_loop(
        head,
        start,
        merged.features,
        merged.speed_mps,
        merged.cost,
        mask,
        steps=steps,
        learning_rate=learning_rate,
        first_order=True,
    )
    return {k: v.detach() for k, v in adapted.items()}


class CostAdapter:
    """Online adaptation of a meta-trained predictor (module docs).

    Args:
        predictor: the predictor whose network holds the meta-parameters now.
        config: the inner loop (default: the one stored in its checkpoint by
            `meta-train`, else `InnerLoopConfig()`).

    `adapt(supports)` -> adapted parameters, from the meta-parameters every time;
    `apply(params)` swaps them into the predictor; `reset()` puts the meta-parameters
    back. `last_adapt_ms` is the latest adaptation's wall time.
    """

    def __init__(
        self, predictor: CostmapPredictor, *, config: InnerLoopConfig | None = None
    ) -> None:
        self.predictor = predictor
        self.config = InnerLoopConfig() if config is None else config
        self.meta_parameters = head_parameters(predictor.network)
        self.last_adapt_ms = math.nan

    @classmethod
    def from_checkpoint(cls, path: Any) -> CostAdapter:
        predictor = CostmapPredictor.from_checkpoint(path)
        return cls(predictor, config=read_inner_loop_config(path))

    def adapt(self, support: SupportSet | Sequence[SupportSet]) -> Params:
        start = time.perf_counter()
        params = adapt(
            self.predictor.network,
            support,
            steps=self.config.steps,
            learning_rate=self.config.learning_rate,
            params=self.meta_parameters,
        )
        self.last_adapt_ms = (time.perf_counter() - start) * 1e3
        return params

    def apply(self, params: Mapping[str, Tensor]) -> None:
        named = dict(self.predictor.network.named_parameters())
        current = self.predictor.inference_is_current()
        with torch.no_grad():
            for k in ADAPTED_PARAMETERS:
                named[k].copy_(params[k])
        if current:
            # Only the head changed: no refold of the backbone (tens of ms).
            self.predictor.refresh_head()

    def reset(self) -> None:
        self.apply(self.meta_parameters)


# --- tasks ----------------------------------------------------------------------------


@dataclass(frozen=True)
class MetaTask:
    """Indices into a sample list: `support` (past, labels known by the first query
    sweep's time) and `query` (the next sweeps), each time-ordered."""

    support: tuple[int, ...]
    query: tuple[int, ...]


def build_tasks(
    samples: Sequence[CostDatasetSample],
    *,
    horizon_secs: float,
    support_sweeps: int,
    query_sweeps: int,
    min_support: int = 1,
) -> list[MetaTask]:
    """Every task of every episode (module docs): one per sweep `q` that has at least
    `min_support` labelled sweeps with `time + horizon_secs <= time(q)`, taking the
    last `support_sweeps` of those and `q` with its next `query_sweeps - 1` sweeps."""
    episodes: dict[str, list[int]] = {}
    for index, sample in enumerate(samples):
        episodes.setdefault(sample.episode or sample.scenario, []).append(index)
    tasks: list[MetaTask] = []
    for indices in episodes.values():
        indices = sorted(indices, key=lambda i: samples[i].time_secs)
        times = np.asarray([samples[i].time_secs for i in indices])
        for position in range(len(indices)):
            known = np.flatnonzero(times + horizon_secs <= times[position] + 1e-6)
            if known.size < min_support:
                continue
            support = tuple(indices[j] for j in known[-support_sweeps:])
            query = tuple(indices[position : position + query_sweeps])
            tasks.append(MetaTask(support, query))
    return tasks


# --- meta-training --------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MetaTrainingConfig:
    """How `meta_train_cost_model` trains.

    Attributes:
        inner: the inner loop and the task shape.
        epochs: passes; each as many outer steps as make the baseline's sweep count
            (`len(train)` sweeps through the backbone per epoch).
        tasks_per_batch: N, tasks per outer step.
        learning_rate: beta, Adam's outer rate; weight_decay: Adam's.
        first_order: detach the inner gradients (FOMAML).
        patience: early stop on the adapted validation query NLL (None: never).
        seed: network initialisation, task order, anomaly model.
        network: the `CostNetwork` settings (its `seed` is replaced by `seed`).
        init: a `CostNetwork` state dict to start from (None: random, as Algorithm 1).
        progress: a tqdm bar.
    """

    inner: InnerLoopConfig = field(default_factory=InnerLoopConfig)
    epochs: int = 10
    tasks_per_batch: int = 2
    learning_rate: float = 2e-3
    weight_decay: float = 1e-5
    first_order: bool = False
    patience: int | None = 4
    seed: int = 0
    network: CostNetworkConfig = field(default_factory=CostNetworkConfig)
    init: Mapping[str, Tensor] | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.tasks_per_batch < 1:
            raise ConfigError("epochs/tasks_per_batch: must be >= 1")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ConfigError(f"learning_rate: must be > 0, got {self.learning_rate}")


@dataclass
class MetaTrainingResult:
    """The meta-trained network (evaluation mode), its curves (outer query NLL per
    epoch on train tasks, adapted query NLL on validation tasks), the epoch restored."""

    network: CostNetwork
    train_nll: list[float]
    validation_nll: list[float]
    best_epoch: int
    num_tasks: int
    secs: float


def _padded(sets: Sequence[SupportSet], channels: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Tasks' cells stacked to `(T, N_max, C)`, `(T, N_max)` x 3 (speed, cost, mask)."""
    n_max = max(1, max(s.num_cells for s in sets))
    t = len(sets)
    features = sets[0].features.new_zeros(t, n_max, channels)
    speed, cost, mask = torch.zeros(t, n_max), torch.zeros(t, n_max), torch.zeros(t, n_max)
    rows = []
    for k, s in enumerate(sets):
        n = s.num_cells
        rows.append(F.pad(s.features, (0, 0, 0, n_max - n)))
        speed[k, :n], cost[k, :n], mask[k, :n] = s.speed_mps, s.cost, 1.0
    features = torch.stack(rows)
    return features, speed, cost, mask


def _cells(features: Tensor, label: Tensor, speed: float) -> SupportSet:
    labelled = torch.isfinite(label)
    return SupportSet(
        features.permute(1, 2, 0)[labelled],
        torch.full((int(labelled.sum()),), float(speed)),
        label[labelled],
    )


class _TaskBatcher:
    """Backbone features of a batch of tasks' sweeps (one forward) and their cells."""

    def __init__(self, samples: Sequence[CostDatasetSample], config: PillarConfig) -> None:
        self.samples = samples
        self.config = config
        self._pillars: dict[int, Any] = {}

    def pillars(self, index: int) -> Any:
        if index not in self._pillars:
            self._pillars[index] = pillarize(self.samples[index].points, **self.config.as_kwargs())
        return self._pillars[index]

    def features(self, network: CostNetwork, indices: Sequence[int]) -> Tensor:
        batch = collate_pillars([self.pillars(i) for i in indices])
        features: Tensor = network.unet(network.bev(batch))
        return features

    def task_sets(
        self, network: CostNetwork, tasks: Sequence[MetaTask]
    ) -> tuple[list[SupportSet], list[SupportSet]]:
        unique = sorted({i for t in tasks for i in (*t.support, *t.query)})
        where = {i: k for k, i in enumerate(unique)}
        features = self.features(network, unique)
        cells = {
            i: _cells(
                features[where[i]],
                torch.from_numpy(self.samples[i].label_cost),
                self.samples[i].speed_mps,
            )
            for i in unique
        }
        support = [SupportSet.concat([cells[i] for i in t.support]) for t in tasks]
        query = [SupportSet.concat([cells[i] for i in t.query]) for t in tasks]
        return support, query


def task_losses(
    network: CostNetwork,
    support: Sequence[SupportSet],
    query: Sequence[SupportSet],
    *,
    inner: InnerLoopConfig,
    first_order: bool,
    params: Mapping[str, Tensor] | None = None,
) -> Tensor:
    """`(T,)` query NLL of each task after the inner loop on its support cells,
    vmapped over tasks; differentiable in the network's parameters."""
    head = CellHead(network)
    start = head_parameters(network, detach=False) if params is None else dict(params)
    channels = network.pillar_net.channels
    s_feat, s_speed, s_cost, s_mask = _padded(support, channels)
    q_feat, q_speed, q_cost, q_mask = _padded(query, channels)

    def one(
        sf: Tensor,
        ss: Tensor,
        sc: Tensor,
        sm: Tensor,
        qf: Tensor,
        qs: Tensor,
        qc: Tensor,
        qm: Tensor,
    ) -> Tensor:
        adapted = inner_loop(
            head,
            start,
            sf,
            ss,
            sc,
            sm,
            steps=inner.steps,
            learning_rate=inner.learning_rate,
            first_order=first_order,
        )
        mu, sigma = functional_call(head, adapted, (qf, qs))
        return masked_nll(mu, sigma, qc, qm)

    losses: Tensor = vmap(one)(s_feat, s_speed, s_cost, s_mask, q_feat, q_speed, q_cost, q_mask)
    return losses


def _validation_nll(
    network: CostNetwork,
    batcher: _TaskBatcher,
    tasks: Sequence[MetaTask],
    inner: InnerLoopConfig,
    tasks_per_batch: int,
) -> float:
    network.eval()
    total, count = 0.0, 0
    for begin in range(0, len(tasks), tasks_per_batch):
        chunk = tasks[begin : begin + tasks_per_batch]
        with torch.no_grad():
            support, query = batcher.task_sets(network, chunk)
        losses = task_losses(network, support, query, inner=inner, first_order=True)
        total += float(losses.detach().sum())
        count += len(chunk)
    return total / count if count else math.nan


def meta_train_cost_model(
    train: Sequence[CostDatasetSample],
    *,
    validation: Sequence[CostDatasetSample] = (),
    pillar_config: PillarConfig,
    horizon_secs: float,
    config: MetaTrainingConfig | None = None,
    validation_tasks_max: int = 64,
) -> MetaTrainingResult:
    """Algorithm 1 on the tasks of `train` (module docs); early-stopped on the adapted
    query NLL of (up to `validation_tasks_max`, evenly thinned) tasks of `validation`."""
    config = MetaTrainingConfig() if config is None else config
    inner = config.inner
    tasks = build_tasks(
        train,
        horizon_secs=horizon_secs,
        support_sweeps=inner.support_sweeps,
        query_sweeps=inner.query_sweeps,
    )
    if not tasks:
        raise InvalidValueError(
            f"train: no task (needs sweeps {horizon_secs} s apart in one episode)"
        )
    val_tasks = build_tasks(
        validation,
        horizon_secs=horizon_secs,
        support_sweeps=inner.support_sweeps,
        query_sweeps=inner.query_sweeps,
    )
    if len(val_tasks) > validation_tasks_max:
        val_tasks = val_tasks[:: math.ceil(len(val_tasks) / validation_tasks_max)]
    torch.manual_seed(config.seed)
    network = CostNetwork(dataclasses.replace(config.network, seed=config.seed))
    if config.init is not None:
        network.load_state_dict(dict(config.init))
    optimiser = torch.optim.Adam(
        network.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    rng = np.random.default_rng(config.seed)
    batcher = _TaskBatcher(train, pillar_config)
    val_batcher = _TaskBatcher(validation, pillar_config)
    sweeps_per_step = config.tasks_per_batch * (inner.support_sweeps + inner.query_sweeps)
    steps_per_epoch = max(1, math.ceil(len(train) / sweeps_per_step))
    train_nll: list[float] = []
    validation_nll: list[float] = []
    best_state: dict[str, Tensor] | None = None
    best_epoch, best_value, stale = 0, math.inf, 0
    start = time.perf_counter()
    bar = tqdm(range(config.epochs), desc="meta-train", unit="epoch", disable=not config.progress)
    for epoch in bar:
        network.train()
        total = 0.0
        for _ in range(steps_per_epoch):
            picked = rng.choice(
                len(tasks), size=min(config.tasks_per_batch, len(tasks)), replace=False
            )
            chunk = [tasks[int(i)] for i in picked]
            support, query = batcher.task_sets(network, chunk)
            loss = task_losses(
                network, support, query, inner=inner, first_order=config.first_order
            ).mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            total += float(loss.detach())
        train_nll.append(total / steps_per_epoch)
        if not math.isfinite(train_nll[-1]):
            raise InvalidValueError(
                f"meta-training diverged in epoch {epoch}; lower the inner or outer rate"
            )
        postfix = {"query_nll": f"{train_nll[-1]:.3f}"}
        if val_tasks:
            validation_nll.append(
                _validation_nll(network, val_batcher, val_tasks, inner, config.tasks_per_batch)
            )
            postfix["val_adapted_nll"] = f"{validation_nll[-1]:.3f}"
            if validation_nll[-1] < best_value:
                best_value, best_epoch, stale = validation_nll[-1], epoch, 0
                best_state = copy.deepcopy(network.state_dict())
            else:
                stale += 1
        else:
            best_epoch = epoch
        bar.set_postfix(postfix)
        if config.patience is not None and stale >= config.patience:
            break
    bar.close()
    if best_state is not None:
        network.load_state_dict(best_state)
    return MetaTrainingResult(
        network=network.eval(),
        train_nll=train_nll,
        validation_nll=validation_nll,
        best_epoch=best_epoch,
        num_tasks=len(tasks),
        secs=time.perf_counter() - start,
    )


def read_inner_loop_config(path: Any) -> InnerLoopConfig | None:
    """The inner loop stored by `meta-train` in a checkpoint's `extra["meta"]["inner"]`
    (None for a checkpoint without one, e.g. `costmap train`'s)."""
    import json

    _, metadata, _ = load_safetensors(path, kind=KIND, format_version=FORMAT_VERSION)
    extra = json.loads(metadata.get("extra", "null")) or {}
    inner = (extra.get("meta") or {}).get("inner")
    if not isinstance(inner, dict):
        return None
    return InnerLoopConfig(
        **{f.name: inner[f.name] for f in dataclasses.fields(InnerLoopConfig) if f.name in inner}
    )
