"""The cost network: shapes, sparse supervision, the speed conditioning, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safenav.errors import ShapeError
from safenav.perception import pillarize, synthetic_os1_sweep
from safenav.perception.network import (
    CostNetwork,
    CostNetworkConfig,
    FourierSpeedFeatures,
    PillarFeatureNet,
    collate_pillars,
    gaussian_nll,
)

WINDOW = {"x_range_m": (-6.4, 6.4), "y_range_m": (-4.8, 4.8)}  # 48 x 64 cells


@pytest.fixture
def batch():  # type: ignore[no-untyped-def]
    sweeps = [pillarize(synthetic_os1_sweep(columns=256, seed=s), **WINDOW) for s in (0, 1)]
    return collate_pillars(sweeps)


def test_output_shapes_and_sigma_positive(batch) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    net = CostNetwork()
    mu, sigma = net(batch, torch.tensor([2.0, 6.0]))
    assert mu.shape == sigma.shape == (2, 48, 64)
    assert (sigma > 0).all()
    with pytest.raises(ShapeError, match="speed_mps"):
        net(batch, torch.tensor([2.0]))


def test_pointnet_is_a_max_over_each_pillars_points() -> None:
    torch.manual_seed(0)
    net = PillarFeatureNet(8).eval()
    features = torch.randn(7, 9)
    pillar = torch.tensor([0, 1, 0, 2, 1, 1, 2])
    out = net(features, pillar, 3)
    h = torch.relu(net.norm(net.linear(features)))
    for q in range(3):
        torch.testing.assert_close(out[q], h[pillar == q].max(dim=0).values)


def test_gradients_flow_only_from_labelled_cells() -> None:
    mu = torch.zeros(1, 4, 5, requires_grad=True)
    sigma = torch.ones(1, 4, 5, requires_grad=True)
    cost = torch.full((1, 4, 5), float("nan"))
    cost[0, 1, 2], cost[0, 3, 0] = 0.5, 1.0
    gaussian_nll(mu, sigma, cost).backward()
    assert mu.grad is not None and sigma.grad is not None
    labelled = torch.isfinite(cost)
    assert (mu.grad[~labelled] == 0).all() and (sigma.grad[~labelled] == 0).all()
    assert (mu.grad[labelled] != 0).all()
    # The value: 0.5 (log s^2 + (mu - c)^2 / s^2) averaged over the labelled cells.
    value = gaussian_nll(mu, sigma, cost).detach()
    assert float(value) == pytest.approx(0.5 * (0.25 + 1.0) / 2)
    # Minimised over sigma at |mu - c|, not (mu - c)^2 (the printed eq. 3's reading).
    s = torch.linspace(0.05, 2.0, 400)
    nll = [gaussian_nll(torch.zeros(1), x[None], torch.ones(1) * 0.5) for x in s]
    best = s[torch.stack(nll).argmin()]
    assert float(best) == pytest.approx(0.5, abs=0.01)


def test_fourier_features_are_stored_and_condition_the_output(batch) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    net = CostNetwork(CostNetworkConfig(num_frequencies=8)).eval()
    state = net.state_dict()
    assert "fourier.frequencies" in state and state["fourier.frequencies"].shape == (8,)
    assert torch.equal(state["fourier.frequencies"], FourierSpeedFeatures(8).frequencies)
    other = CostNetwork(CostNetworkConfig(num_frequencies=8, seed=1))
    assert not torch.equal(other.fourier.frequencies, net.fourier.frequencies)
    other.load_state_dict(state)
    assert torch.equal(other.fourier.frequencies, net.fourier.frequencies)
    with torch.no_grad():
        mu_slow, sigma_slow = net(batch, torch.tensor([1.0, 1.0]))
        mu_fast, sigma_fast = net(batch, torch.tensor([8.0, 8.0]))
        mu_again, _ = net(batch, torch.tensor([1.0, 1.0]))
    assert not torch.allclose(mu_slow, mu_fast) and not torch.allclose(sigma_slow, sigma_fast)
    torch.testing.assert_close(mu_slow, mu_again)
    # Speeds beyond 20 m/s are clamped.
    f = net.fourier(torch.tensor([20.0, 35.0, -1.0, 0.0]))
    torch.testing.assert_close(f[0], f[1])
    torch.testing.assert_close(f[2], f[3])


def test_training_on_a_tiny_batch_beats_the_best_constant_prediction(batch) -> None:  # type: ignore[no-untyped-def]
    """Overfitting two labelled sweeps: the loss ends well below the NLL of the best
    constant prediction (the labels' mean and std, the closed-form minimiser over
    constants), which the untrained network starts far above. The reference is computed
    from the labels, so the margin does not depend on the CPU's rounding."""
    torch.manual_seed(0)
    net = CostNetwork(CostNetworkConfig(pillar_channels=8, unet_depth=1, num_frequencies=8))
    rng = np.random.default_rng(0)
    cost = torch.full((2, 48, 64), float("nan"))
    rows, cols = rng.integers(0, 48, 60), rng.integers(0, 64, 60)
    cost[0, rows, cols] = torch.from_numpy(rng.uniform(0, 1, 60)).float()
    cost[1, rows, cols] = 0.2
    speed = torch.tensor([3.0, 7.0])
    labels = cost[torch.isfinite(cost)].double()
    best_constant = float(0.5 * (torch.log(labels.var(unbiased=False)) + 1.0))
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = []
    for _ in range(400):
        optimiser.zero_grad()
        loss = gaussian_nll(*net(batch, speed), cost)
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
        if np.mean(losses[-5:]) < best_constant - 0.5:
            break
    assert losses[0] > best_constant + 0.5
    assert np.mean(losses[-5:]) < best_constant - 0.5, (losses[0], losses[-5:], best_constant)


@pytest.mark.parametrize("norm", ["batch", "group"])
def test_inference_network_matches_the_eager_network(batch, norm: str) -> None:  # type: ignore[no-untyped-def]
    """The folded, fused, channels-last evaluation copy computes the same function as
    `CostNetwork.eval()`, on trained (non-trivial) batch-norm statistics, an odd grid
    (U-Net padding) and in chunks of points."""
    torch.manual_seed(0)
    net = CostNetwork(CostNetworkConfig(pillar_channels=8, num_frequencies=8, norm=norm))
    with torch.no_grad():
        for _ in range(3):  # training-mode passes move the running statistics
            net(batch, torch.tensor([2.0, 6.0]))
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d | torch.nn.BatchNorm1d):
                module.weight.uniform_(0.5, 2.0)
                module.bias.uniform_(-0.5, 0.5)
    net.eval()
    fast = net.for_inference()
    for window in (WINDOW, {"x_range_m": (-6.2, 6.4), "y_range_m": (-4.6, 4.8)}):  # 47 x 63
        sweep = pillarize(synthetic_os1_sweep(columns=256, seed=4), **window)
        with torch.no_grad():
            mu, sigma = net(collate_pillars([sweep]), torch.tensor([4.0]))
        got_mu, got_sigma = fast(sweep, 4.0)
        assert got_mu.shape == sweep.grid_shape
        torch.testing.assert_close(got_mu, mu[0], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(got_sigma, sigma[0], rtol=1e-4, atol=1e-5)
    # Chunks of points give the same canvas as one pass.
    cells = torch.from_numpy(
        (
            sweep.pillar_coords[:, 0].astype("int64") * sweep.grid_shape[1]
            + sweep.pillar_coords[:, 1]
        )[sweep.point_pillar]
    )
    features = torch.from_numpy(sweep.point_features)
    whole = fast.scatter(fast.pointnet(features), cells, sweep.grid_shape)
    chunked = fast.bev(sweep, chunk_points=1000)
    assert torch.equal(whole, chunked)
    assert whole.is_contiguous(memory_format=torch.channels_last)
    # A snapshot: later weight changes are not seen.
    with torch.no_grad():
        net.head_out.bias.add_(1.0)
    torch.testing.assert_close(fast(sweep, 4.0)[0], got_mu)
