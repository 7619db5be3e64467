"""MAML of the cost network (`safenav.perception.meta`): the inner loop against a
hand-written first-order loop, second-order gradients against finite differences,
adaptation on a segment whose terrain shifted, the task sampler's time discipline, the
run-time adapter, and meta-training end to end on a tiny synthetic dataset."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from safenav.cli import main
from safenav.errors import InvalidValueError
from safenav.perception.dataset import CostDatasetSample, save_cost_dataset
from safenav.perception.meta import (
    ADAPTED_PARAMETERS,
    CellHead,
    CostAdapter,
    InnerLoopConfig,
    MetaTrainingConfig,
    SupportSet,
    adapt,
    build_tasks,
    head_parameters,
    inner_loop,
    masked_nll,
    meta_train_cost_model,
    read_inner_loop_config,
    support_from_features,
    task_losses,
)
from safenav.perception.network import CostNetwork, CostNetworkConfig
from safenav.perception.pillars import PillarConfig
from safenav.perception.predictor import CostmapPredictor
from safenav.perception.training import predict_batch
from safenav.workflows.table1 import (
    ROWS,
    FamilyErrors,
    adaptation_sweep,
    check_split,
    evaluate_adaptation,
    summarise_table1,
)

TINY = CostNetworkConfig(pillar_channels=2, head_channels=3, num_frequencies=2, unet_depth=1)


def tiny_network(seed: int = 0, dtype: torch.dtype = torch.float32) -> CostNetwork:
    torch.manual_seed(seed)
    return CostNetwork(TINY).to(dtype)


def cells(n: int, seed: int, dtype: torch.dtype = torch.float32) -> SupportSet:
    g = torch.Generator().manual_seed(seed)
    return SupportSet(
        torch.rand(n, TINY.pillar_channels, generator=g, dtype=dtype) * 2,
        torch.rand(n, generator=g, dtype=dtype) * 10,
        torch.rand(n, generator=g, dtype=dtype),
    )


def reference_head(
    network: CostNetwork, p: dict[str, torch.Tensor], features: torch.Tensor, speed: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The head written out by hand: 1x1 convolutions as einsums, Fourier features
    recomputed from the stored frequencies."""
    v = (speed / network.fourier.max_speed_mps).clamp(0, 1)
    angle = 2 * np.pi * v[:, None] * network.fourier.frequencies[None, :]
    fourier = torch.cat([torch.cos(angle), torch.sin(angle)], 1)
    hidden = torch.einsum("oc,nc->no", p["head_in.weight"][:, :, 0, 0], features)
    hidden = torch.relu(hidden + p["head_in.bias"] + fourier @ p["speed_in.weight"].T)
    raw = torch.einsum("oc,nc->no", p["head_out.weight"][:, :, 0, 0], hidden) + p["head_out.bias"]
    sigma = torch.log1p(torch.exp(raw[:, 1])) + network.config.sigma_min
    return raw[:, 0], sigma


def reference_nll(mu: torch.Tensor, sigma: torch.Tensor, cost: torch.Tensor) -> torch.Tensor:
    return (torch.log(sigma) + 0.5 * (mu - cost) ** 2 / sigma**2).mean()


def test_cell_head_is_the_network_head() -> None:
    network = tiny_network()
    s = cells(11, 1)
    image = s.features.T[None, :, None, :]  # (1, C, 1, N)
    for k in range(3):
        mu_img, sigma_img = network.head(image, s.speed_mps[k : k + 1])
        mu, sigma = CellHead(network)(s.features, s.speed_mps[k].expand(11))
        torch.testing.assert_close(mu, mu_img[0, 0])
        torch.testing.assert_close(sigma, sigma_img[0, 0])


def test_inner_loop_matches_a_hand_written_first_order_loop() -> None:
    network = tiny_network()
    s = cells(13, 2)
    steps, alpha = 4, 0.05
    p = {k: v.clone().requires_grad_(True) for k, v in head_parameters(network).items()}
    for _ in range(steps):
        loss = reference_nll(*reference_head(network, p, s.features, s.speed_mps), s.cost)
        grads = torch.autograd.grad(loss, list(p.values()))
        p = {
            k: (v - alpha * g).detach().requires_grad_(True)
            for (k, v), g in zip(p.items(), grads, strict=True)
        }
    got = inner_loop(
        CellHead(network),
        head_parameters(network),
        s.features,
        s.speed_mps,
        s.cost,
        torch.ones(13),
        steps=steps,
        learning_rate=alpha,
        first_order=True,
    )
    assert set(got) == set(ADAPTED_PARAMETERS)
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(got[k], p[k].detach(), rtol=1e-5, atol=1e-6)
    # The steps moved the parameters: a no-op loop would not pass the comparison above
    # against a reference that moved.
    assert float((got["head_out.bias"] - network.head_out.bias.detach()).abs().max()) > 1e-3
    # `adapt` is the same first-order loop.
    adapted = adapt(network, s, steps=steps, learning_rate=alpha)
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(adapted[k], got[k])


def test_padding_under_the_mask_changes_nothing() -> None:
    network = tiny_network()
    s = cells(9, 3)
    pad = cells(5, 4)
    features = torch.cat([s.features, pad.features * 100])
    speed = torch.cat([s.speed_mps, pad.speed_mps])
    cost = torch.cat([s.cost, pad.cost])
    mask = torch.cat([torch.ones(9), torch.zeros(5)])
    kw = {"steps": 3, "learning_rate": 0.05, "first_order": True}
    a = inner_loop(CellHead(network), head_parameters(network), features, speed, cost, mask, **kw)
    b = inner_loop(
        CellHead(network),
        head_parameters(network),
        s.features,
        s.speed_mps,
        s.cost,
        torch.ones(9),
        **kw,
    )
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(a[k], b[k])


def test_second_order_meta_gradient_matches_finite_differences() -> None:
    network = tiny_network(dtype=torch.float64)
    head = CellHead(network)
    support, query = cells(10, 5, torch.float64), cells(8, 6, torch.float64)
    theta = head_parameters(network)

    def outer(p: dict[str, torch.Tensor], *, first_order: bool) -> torch.Tensor:
        adapted = inner_loop(
            head,
            p,
            support.features,
            support.speed_mps,
            support.cost,
            torch.ones(10, dtype=torch.float64),
            steps=2,
            learning_rate=0.1,
            first_order=first_order,
        )
        mu, sigma = torch.func.functional_call(head, adapted, (query.features, query.speed_mps))
        return masked_nll(mu, sigma, query.cost, torch.ones(8, dtype=torch.float64))

    p = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
    second = dict(
        zip(p, torch.autograd.grad(outer(p, first_order=False), list(p.values())), strict=True)
    )
    p = {k: v.clone().requires_grad_(True) for k, v in theta.items()}
    first = dict(
        zip(p, torch.autograd.grad(outer(p, first_order=True), list(p.values())), strict=True)
    )
    eps = 1e-6
    largest_gap = 0.0
    for name in ADAPTED_PARAMETERS:
        flat = theta[name].reshape(-1)
        for j in range(flat.numel()):
            plus = {k: v.clone() for k, v in theta.items()}
            minus = {k: v.clone() for k, v in theta.items()}
            plus[name].view(-1)[j] += eps
            minus[name].view(-1)[j] -= eps
            with torch.no_grad():
                fd = (outer(plus, first_order=False) - outer(minus, first_order=False)) / (2 * eps)
            assert float(second[name].reshape(-1)[j]) == pytest.approx(
                float(fd), rel=1e-5, abs=1e-7
            )
            largest_gap = max(largest_gap, abs(float(first[name].reshape(-1)[j] - fd)))
    # First order drops the Hessian term: it is measurably not the true gradient here,
    # so the comparison above does test the second-order path.
    assert largest_gap > 1e-3


def test_vmapped_task_losses_equal_a_loop_over_tasks_and_reach_the_backbone() -> None:
    network = tiny_network()
    inner = InnerLoopConfig(steps=2, learning_rate=0.05)
    support = [cells(7, 10), cells(12, 11), cells(3, 12)]
    query = [cells(5, 13), cells(9, 14), cells(4, 15)]
    batched = task_losses(network, support, query, inner=inner, first_order=False)
    for k in range(3):
        single = task_losses(
            network, support[k : k + 1], query[k : k + 1], inner=inner, first_order=False
        )
        torch.testing.assert_close(batched[k], single[0])
    # Gradients reach the meta-parameters of the head.
    batched.mean().backward()
    assert (
        network.head_out.bias.grad is not None and float(network.head_out.bias.grad.abs().sum()) > 0
    )


def test_adaptation_lowers_the_nll_on_a_segment_whose_terrain_shifted() -> None:
    network = tiny_network(7)
    head = CellHead(network)
    # Terrain of a new class: the same geometry (features) costs 0.3 more than the
    # network predicts, plus noise; adapt on the segment's past cells, score its next.
    g = torch.Generator().manual_seed(8)
    past, future = cells(60, 20), cells(60, 21)
    for segment in (past, future):
        with torch.no_grad():
            mu, _ = head(segment.features, segment.speed_mps)
        segment.cost.copy_(mu + 0.3 + 0.02 * torch.randn(60, generator=g))

    def nll(params: dict[str, torch.Tensor]) -> float:
        with torch.no_grad():
            mu, sigma = torch.func.functional_call(
                head, params, (future.features, future.speed_mps)
            )
            return float(masked_nll(mu, sigma, future.cost, torch.ones(60)))

    adapted = adapt(network, past, steps=10, learning_rate=0.05)
    before, after = nll(head_parameters(network)), nll(adapted)
    assert after < before - 0.5
    with torch.no_grad():
        mu, _ = torch.func.functional_call(head, adapted, (future.features, future.speed_mps))
    # Before adaptation the squared error is the shift itself, 0.3^2.
    assert float((mu - future.cost).pow(2).mean()) < 0.2 * 0.3**2


def sample(
    episode: str, t: float, *, rows: int = 8, cols: int = 8, seed: int = 0, family: str = "rough"
) -> CostDatasetSample:
    rng = np.random.default_rng(seed)
    points = np.column_stack(
        [
            rng.uniform(0.1, 1.5, 300),
            rng.uniform(-0.7, 0.7, 300),
            rng.uniform(-0.3, 0.3, 300),
            rng.uniform(0, 1, 300),
        ]
    ).astype(np.float32)
    label = np.full((rows, cols), np.nan, np.float32)
    label[2:6, 3] = rng.uniform(0, 1, 4)
    return CostDatasetSample(
        points=points,
        label_cost=label,
        label_speed=np.where(np.isfinite(label), 5.0, np.nan).astype(np.float32),
        speed_mps=5.0,
        env_family=family,
        scenario=episode,
        time_secs=t,
        episode=episode,
    )


def test_tasks_use_only_labels_complete_before_the_query_and_one_episode() -> None:
    samples = [sample("a", t, seed=i) for i, t in enumerate([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])]
    samples += [sample("b", t, seed=10 + i) for i, t in enumerate([0.5, 1.5, 2.5, 3.5])]
    tasks = build_tasks(samples, horizon_secs=2.0, support_sweeps=2, query_sweeps=2)
    assert tasks
    for task in tasks:
        episodes = {samples[i].episode for i in (*task.support, *task.query)}
        assert len(episodes) == 1
        t_query = samples[task.query[0]].time_secs
        assert all(samples[i].time_secs + 2.0 <= t_query + 1e-9 for i in task.support)
        assert len(task.support) <= 2 and len(task.query) <= 2
    # Sweep a@4 s: labels of a@0, a@1, a@2 are complete; the last two are kept.
    at4 = next(
        t
        for t in tasks
        if samples[t.query[0]].time_secs == 4.0 and samples[t.query[0]].episode == "a"
    )
    assert [samples[i].time_secs for i in at4.support] == [1.0, 2.0]
    assert [samples[i].time_secs for i in at4.query] == [4.0, 5.0]
    # The first two seconds of each drive have no support: no task.
    assert all(samples[t.query[0]].time_secs >= 2.0 for t in tasks)


def test_support_from_features_takes_the_labelled_cells() -> None:
    features = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)
    label = np.full((3, 4), np.nan, np.float32)
    label[1, 2], label[2, 0] = 0.25, 0.75
    s = support_from_features(features, label, speed_mps=4.0)
    torch.testing.assert_close(s.features, torch.tensor([[6.0, 18.0], [8.0, 20.0]]))
    torch.testing.assert_close(s.cost, torch.tensor([0.25, 0.75]))
    torch.testing.assert_close(s.speed_mps, torch.tensor([4.0, 4.0]))


def test_adapter_starts_from_the_meta_parameters_applies_and_resets() -> None:
    network = tiny_network(3)
    predictor = CostmapPredictor(
        network, pillar_config=PillarConfig(x_range_m=(0.0, 1.6), y_range_m=(-0.8, 0.8))
    )
    adapter = CostAdapter(predictor, config=InnerLoopConfig(steps=3, learning_rate=0.05))
    meta = head_parameters(network)
    s = cells(20, 30)
    first = adapter.adapt(s)
    adapter.apply(first)
    second = adapter.adapt(s)  # from the meta-parameters again, not from `first`
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(first[k], second[k])
    assert adapter.last_adapt_ms >= 0
    points = sample("a", 0.0).points
    adapted_mu = predictor.predict_sensor(points, speed_mps=5.0).mu
    adapter.reset()
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(dict(network.named_parameters())[k].detach(), meta[k])
    meta_mu = predictor.predict_sensor(points, speed_mps=5.0).mu
    assert float(np.abs(adapted_mu - meta_mu).max()) > 1e-4


def test_apply_updates_the_fast_inference_head_as_a_full_refold_would() -> None:
    predictor = CostmapPredictor(
        tiny_network(4), pillar_config=PillarConfig(x_range_m=(0.0, 1.6), y_range_m=(-0.8, 0.8))
    )
    points = sample("a", 0.0).points
    predictor.predict_sensor(points, speed_mps=5.0)  # builds the inference copy
    folded = predictor._inference
    adapter = CostAdapter(predictor, config=InnerLoopConfig(steps=3, learning_rate=0.05))
    adapter.apply(adapter.adapt(cells(20, 31)))
    assert predictor.inference_is_current() and predictor._inference is folded  # no refold
    refreshed = predictor.predict_sensor(points, speed_mps=5.0).mu
    predictor._inference = None  # force a full refold of the adapted network
    refolded = predictor.predict_sensor(points, speed_mps=5.0).mu
    np.testing.assert_allclose(refreshed, refolded, rtol=1e-5, atol=1e-6)
    adapter.reset()
    meta_mu = predictor.predict_sensor(points, speed_mps=5.0).mu
    assert float(np.abs(meta_mu - refreshed).max()) > 1e-4


def test_meta_training_runs_saves_and_reads_back_its_inner_loop(tmp_path: Path) -> None:
    config = PillarConfig(x_range_m=(0.0, 1.6), y_range_m=(-0.8, 0.8))
    train = [sample(f"e{e}", float(t), seed=10 * e + t) for e in range(2) for t in range(6)]
    validation = [sample("v", float(t), seed=100 + t) for t in range(5)]
    inner = InnerLoopConfig(steps=2, learning_rate=0.01, support_sweeps=2, query_sweeps=2)
    result = meta_train_cost_model(
        train,
        validation=validation,
        pillar_config=config,
        horizon_secs=2.0,
        config=MetaTrainingConfig(
            inner=inner, epochs=2, network=TINY, progress=False, patience=None
        ),
    )
    assert len(result.train_nll) == 2 and all(np.isfinite(result.train_nll))
    assert len(result.validation_nll) == 2 and result.num_tasks > 0
    predictor = CostmapPredictor(result.network, pillar_config=config)
    path = predictor.save(
        tmp_path / "meta.safetensors",
        extra={
            "meta": {
                "inner": {"steps": 2, "learning_rate": 0.01, "support_sweeps": 2, "query_sweeps": 2}
            }
        },
    )
    assert read_inner_loop_config(path) == inner
    adapter = CostAdapter.from_checkpoint(path)
    assert adapter.config == inner
    plain = CostmapPredictor(tiny_network()).save(tmp_path / "plain.safetensors")
    assert read_inner_loop_config(plain) is None


# --- Table I ----------------------------------------------------------------------------

SMALL_GRID = PillarConfig(x_range_m=(0.0, 1.6), y_range_m=(-0.8, 0.8))


def course_samples(course: str, times: list[float], *, seed: int) -> list[CostDatasetSample]:
    family = course.rpartition("-")[0]
    return [
        dataclasses.replace(sample(course, t, seed=seed + k, family=family), scenario=course)
        for k, t in enumerate(times)
    ]


def test_table1_rows_against_an_independent_dense_prediction() -> None:
    baseline, meta = tiny_network(1), tiny_network(2)
    held = course_samples("rough-1000000", [0.0, 1.0, 2.0, 3.0, 4.0], seed=40)
    held += course_samples("grassland-1000001", [0.0, 1.0, 2.0, 3.0], seed=50)
    inner = InnerLoopConfig(steps=3, learning_rate=0.05, support_sweeps=2, query_sweeps=1)
    errors = evaluate_adaptation(
        baseline, meta, held, pillar_config=SMALL_GRID, horizon_secs=2.0, inner=inner
    )
    mse = errors.mse()
    # Queries: sweeps with a complete support label 2 s before, i.e. t >= 2 s.
    for family, course in (("rough", "rough-1000000"), ("grassland", "grassland-1000001")):
        queries = [s for s in held if s.scenario == course and s.time_secs >= 2.0]
        assert errors.sweeps[family] == len(queries)
        for row, network in (("baseline", baseline), ("without_adaptation", meta)):
            mu, _ = predict_batch(network, queries, SMALL_GRID)  # the dense image head
            labels = np.stack([q.label_cost for q in queries])
            finite = np.isfinite(labels)
            expected = float(np.mean((mu[finite] - labels[finite]) ** 2))
            assert mse[row][family] == pytest.approx(expected, rel=1e-4)
        # The adapted rows differ from the unadapted ones (the inner loop ran).
        assert mse["with_adaptation"][family] != pytest.approx(mse["without_adaptation"][family])
    # With no inner step, "w." is "w.o.".
    still = evaluate_adaptation(
        baseline,
        meta,
        held,
        pillar_config=SMALL_GRID,
        horizon_secs=2.0,
        inner=dataclasses.replace(inner, steps=0),
    ).mse()
    for family in ("rough", "grassland"):
        assert still["with_adaptation"][family] == pytest.approx(
            still["without_adaptation"][family], rel=1e-6
        )


def test_adaptation_sweep_continues_the_inner_loop_and_matches_the_table_rows() -> None:
    baseline, meta = tiny_network(1), tiny_network(2)
    held = course_samples("rough-1000000", [0.0, 1.0, 2.0, 3.0, 4.0], seed=40)
    inner = InnerLoopConfig(steps=3, learning_rate=0.05, support_sweeps=2, query_sweeps=1)
    table = evaluate_adaptation(
        baseline, meta, held, pillar_config=SMALL_GRID, horizon_secs=2.0, inner=inner
    ).mse()
    rows = adaptation_sweep(
        {"meta": meta, "baseline": baseline},
        held,
        pillar_config=SMALL_GRID,
        horizon_secs=2.0,
        learning_rate=0.05,
        steps=[3, 0, 1],
        support_sweeps=[2],
    )
    mse = {(r["network"], r["steps"]): r["sse"] / r["cells"] for r in rows}
    assert mse[("meta", 0)] == pytest.approx(table["without_adaptation"]["rough"], rel=1e-5)
    assert mse[("baseline", 0)] == pytest.approx(table["baseline"]["rough"], rel=1e-5)
    # 1 step then 2 more is the 3-step loop of the table.
    assert mse[("meta", 3)] == pytest.approx(table["with_adaptation"]["rough"], rel=1e-4)
    assert mse[("baseline", 3)] == pytest.approx(table["baseline_adapted"]["rough"], rel=1e-4)
    assert mse[("meta", 1)] != pytest.approx(mse[("meta", 3)])


def test_table1_split_rejects_training_courses_in_held_out_data_and_the_reverse() -> None:
    train = course_samples("rough-0000003", [0.0, 1.0], seed=1)
    held = course_samples("rough-1000000", [0.0, 1.0], seed=2)
    check_split(train, held)
    with pytest.raises(InvalidValueError, match="--held-out-data"):
        check_split(train, held + course_samples("rough-0000004", [0.0], seed=3))
    with pytest.raises(InvalidValueError, match="--held-out-data"):
        check_split(train, held + course_samples("q3", [0.0], seed=3))
    with pytest.raises(InvalidValueError, match="--data"):
        check_split(train + course_samples("unpaved-1000002", [0.0], seed=4), held)


def test_table1_summary_counts_the_paper_ordering_only_beyond_the_seed_spread() -> None:
    def seed_errors(b: float, wo: float, w: float) -> FamilyErrors:
        e = FamilyErrors(cells={"rough": 10}, sweeps={"rough": 2})
        for row, v in zip(ROWS, (b, wo, w, b), strict=True):
            e.add(row, "rough", 10 * v)
        return e

    clear = summarise_table1([seed_errors(0.30, 0.20, 0.10), seed_errors(0.32, 0.21, 0.11)])
    assert clear["families_in_paper_order"] == 1
    assert clear["table"]["baseline"]["rough"]["mean"] == pytest.approx(0.31)
    assert clear["table"]["baseline"]["rough"]["std"] == pytest.approx(np.std([0.3, 0.32], ddof=1))
    # w. below w.o. by less than the seeds' spread: not counted.
    noisy = summarise_table1([seed_errors(0.30, 0.20, 0.10), seed_errors(0.30, 0.10, 0.19)])
    assert noisy["ordering"]["rough"]["with_below_without"] is False
    assert noisy["families_in_paper_order"] == 0


def test_experiment_table1_cli_writes_the_table_and_resumes(tmp_path: Path) -> None:
    train = [
        s
        for e in range(3)
        for s in course_samples(f"rough-{e:07d}", [float(t) for t in range(8)], seed=10 * e)
    ]
    held = course_samples("rough-1000000", [float(t) for t in range(6)], seed=90)
    held += course_samples("unpaved-1000000", [float(t) for t in range(6)], seed=95)
    for path, samples in (("train.npz", train), ("held.npz", held)):
        save_cost_dataset(samples, tmp_path / path, pillar_config=SMALL_GRID, horizon_secs=2.0)
    argv = [
        "experiment",
        "table1",
        "--data",
        str(tmp_path / "train.npz"),
        "--held-out-data",
        str(tmp_path / "held.npz"),
        "--out",
        str(tmp_path / "t1"),
        "--seeds",
        "0",
        "1",
        "--epochs",
        "1",
        "--pillar-channels",
        "2",
        "--head-channels",
        "3",
        "--unet-depth",
        "1",
        "--support-sweeps",
        "2",
        "--query-sweeps",
        "2",
        "--inner-steps",
        "2",
        "--anomaly-steps",
        "5",
        "--validation-fraction",
        "0.3",
        "--quiet",
        "--sweep-steps",
        "0",
        "2",
    ]
    assert main(argv) == 0
    sweep = list(
        csv.DictReader((tmp_path / "t1" / "adaptation_sweep.csv").read_text().splitlines())
    )
    assert {(r["network"], r["steps"]) for r in sweep} == {
        (n, s) for n in ("meta", "baseline") for s in ("0", "2")
    }
    rows = list(csv.DictReader((tmp_path / "t1" / "table1.csv").read_text().splitlines()))
    assert {(r["row"], r["family"]) for r in rows} == {
        (row, family) for row in ROWS for family in ("unpaved", "rough")
    }
    assert all(r["seeds"] == "2" and float(r["mse_std"]) >= 0 for r in rows)
    md = (tmp_path / "t1" / "table1.md").read_text()
    assert "w. Adaptation" in md and "experiment table1" in md
    checkpoint = tmp_path / "t1" / "models" / "meta-seed0.safetensors"
    assert read_inner_loop_config(checkpoint) == InnerLoopConfig(
        steps=2, learning_rate=0.01, support_sweeps=2, query_sweeps=2
    )
    # A second run evaluates nothing again and writes the same table.
    before = (tmp_path / "t1" / "table1.csv").read_text()
    stamp = (tmp_path / "t1" / "seeds" / "seed0.json").stat().st_mtime_ns
    sweep0 = tmp_path / "t1" / "seeds" / "sweep0.json"
    sweep_stamp = sweep0.stat().st_mtime_ns
    assert main(argv) == 0
    assert (tmp_path / "t1" / "seeds" / "seed0.json").stat().st_mtime_ns == stamp
    assert sweep0.stat().st_mtime_ns == sweep_stamp
    assert (tmp_path / "t1" / "table1.csv").read_text() == before
    # Another sweep is computed anew, from the kept models and evaluations.
    model = tmp_path / "t1" / "models" / "meta-seed0.safetensors"
    model_stamp = model.stat().st_mtime_ns
    assert main([*argv[:-2], "1"]) == 0
    assert sweep0.stat().st_mtime_ns != sweep_stamp
    assert model.stat().st_mtime_ns == model_stamp
    assert (tmp_path / "t1" / "seeds" / "seed0.json").stat().st_mtime_ns == stamp
    sweep = list(
        csv.DictReader((tmp_path / "t1" / "adaptation_sweep.csv").read_text().splitlines())
    )
    assert {r["steps"] for r in sweep} == {"1"}
    assert (tmp_path / "t1" / "table1.csv").read_text() == before
    # Killed after seed 1's models were saved but before its evaluation: the rerun
    # evaluates the kept models (training nothing again) and writes the same table.
    (tmp_path / "t1" / "seeds" / "seed1.json").unlink()
    models = sorted((tmp_path / "t1" / "models").glob("*-seed1.*"))
    assert [m.name for m in models] == [
        f"{n}-seed1.{e}" for n in ("baseline", "meta") for e in ("json", "safetensors")
    ]
    stamps = [m.stat().st_mtime_ns for m in models]
    assert main(argv) == 0
    assert [m.stat().st_mtime_ns for m in models] == stamps
    assert (tmp_path / "t1" / "table1.csv").read_text() == before
    # Other settings evaluate and train anew, every seed.
    seed0 = tmp_path / "t1" / "seeds" / "seed0.json"
    stamp = seed0.stat().st_mtime_ns
    other = [*argv[:-2], "--learning-rate", "0.005", "--out", str(tmp_path / "t1")]
    assert main([*other, "--sweep-steps", "0", "2"]) == 0
    assert models[1].stat().st_mtime_ns != stamps[1]
    assert seed0.stat().st_mtime_ns != stamp
    # Held-out data from a training course is refused, naming the option.
    save_cost_dataset(train[:3], tmp_path / "bad.npz", pillar_config=SMALL_GRID, horizon_secs=2.0)
    bad = [a if a != str(tmp_path / "held.npz") else str(tmp_path / "bad.npz") for a in argv]
    assert main(bad) == 2


def test_costmap_meta_train_cli_writes_a_checkpoint_with_its_inner_loop(tmp_path: Path) -> None:
    train = [
        s
        for e in range(2)
        for s in course_samples(f"rough-{e:07d}", [float(t) for t in range(8)], seed=10 * e)
    ]
    save_cost_dataset(train, tmp_path / "train.npz", pillar_config=SMALL_GRID, horizon_secs=2.0)
    out = tmp_path / "meta.safetensors"
    argv = ["costmap", "meta-train", "--data", str(tmp_path / "train.npz"), "--out", str(out)]
    argv += ["--epochs", "1", "--pillar-channels", "2", "--head-channels", "3"]
    argv += ["--unet-depth", "1", "--support-sweeps", "2", "--query-sweeps", "2"]
    argv += ["--inner-steps", "3", "--inner-learning-rate", "0.02", "--first-order"]
    argv += ["--anomaly-steps", "5", "--quiet"]
    assert main(argv) == 0
    assert read_inner_loop_config(out) == InnerLoopConfig(
        steps=3, learning_rate=0.02, support_sweeps=2, query_sweeps=2
    )
    adapter = CostAdapter.from_checkpoint(out)
    assert adapter.predictor.anomaly is not None and adapter.config.steps == 3
    # A bad inner loop is refused, naming the setting.
    assert main([*argv[:4], "--inner-steps", "-1", "--out", str(tmp_path / "x.safetensors")]) == 2
