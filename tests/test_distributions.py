"""The squashed Gaussian with a learned curve: its log-probability against sampled actions, autograd and float64."""

from __future__ import annotations

import math

import pytest
import torch as th
from stable_baselines3.common.distributions import StateDependentNoiseDistribution

from sb3_paramact.heads.distributions import (
    ParamSquashedGaussianDistribution,
    log_abs_det_jacobian,
    squash_actions,
    unsquash_actions,
)

SQUASHES = ["tanh", "sigmoid"]
N_SAMPLES = 4_000_000


def distribution(mean: list[float], std: list[float], k: list[float], x0: list[float], squash: str):
    """A one-state distribution (batch of 1) with the given parameters."""
    dist = ParamSquashedGaussianDistribution(len(mean), squash)
    as_row = lambda values: th.tensor([values], dtype=th.float32)  # noqa: E731
    return dist.proba_distribution(as_row(mean), as_row(std).log(), as_row(k), as_row(x0))


def sample(dist: ParamSquashedGaussianDistribution, n: int, seed: int = 0) -> th.Tensor:
    """``n`` actions of the one-state distribution (its parameters repeated ``n`` times)."""
    gaussian = dist.gaussian.distribution  # type: ignore[union-attr]
    many = ParamSquashedGaussianDistribution(dist.action_dim, dist.squash)
    assert dist.k is not None and dist.x0 is not None
    many.proba_distribution(
        gaussian.mean.expand(n, -1), gaussian.stddev.log().expand(n, -1), dist.k.expand(n, -1), dist.x0.expand(n, -1)
    )
    th.manual_seed(seed)
    with th.no_grad():
        return many.sample()


def density(dist: ParamSquashedGaussianDistribution, actions: th.Tensor) -> th.Tensor:
    """``exp(log_prob)`` of ``actions`` (a batch of any size) under the one-state distribution."""
    gaussian = dist.gaussian.distribution  # type: ignore[union-attr]
    n = len(actions)
    many = ParamSquashedGaussianDistribution(dist.action_dim, dist.squash)
    assert dist.k is not None and dist.x0 is not None
    many.proba_distribution(
        gaussian.mean.expand(n, -1), gaussian.stddev.log().expand(n, -1), dist.k.expand(n, -1), dist.x0.expand(n, -1)
    )
    with th.no_grad():
        return many.log_prob(actions).double().exp()


def bin_masses(dist: ParamSquashedGaussianDistribution, edges: th.Tensor, points_per_bin: int) -> th.Tensor:
    """Probability of each bin of ``edges`` (per dimension: a grid) by the midpoint rule on ``exp(log_prob)``."""
    n_bins = len(edges) - 1
    width = (edges[1] - edges[0]).item()
    fine = th.linspace(-1.0, 1.0, n_bins * points_per_bin + 1, dtype=th.float64)
    mids = (fine[:-1] + fine[1:]) / 2
    step = width / points_per_bin
    grids = th.meshgrid(*[mids] * dist.action_dim, indexing="ij")
    points = th.stack([g.reshape(-1) for g in grids], dim=1).float()
    values = density(dist, points) * step**dist.action_dim
    shape = [n_bins, points_per_bin] * dist.action_dim
    values = values.reshape(*[len(mids)] * dist.action_dim).reshape(shape)
    return values.sum(dim=tuple(range(1, 2 * dist.action_dim, 2)))


def empirical_masses(actions: th.Tensor, n_bins: int) -> th.Tensor:
    """Fraction of ``actions`` in each bin of the regular grid over ``[-1, 1]^d``."""
    index = ((actions.double() + 1.0) / 2.0 * n_bins).long().clamp(0, n_bins - 1)
    flat = th.zeros(len(actions), dtype=th.long)
    for d in range(actions.shape[1]):
        flat = flat * n_bins + index[:, d]
    counts = th.bincount(flat, minlength=n_bins ** actions.shape[1]).double()
    return (counts / len(actions)).reshape(*[n_bins] * actions.shape[1])


@pytest.mark.parametrize("squash", SQUASHES)
@pytest.mark.parametrize(
    ("mean", "std", "k", "x0", "n_bins"),
    [
        ([0.4], [0.7], [1.6], [0.2], 40),  # 1-D
        ([0.3, -0.5], [0.5, 0.8], [1.5, 0.7], [0.2, -0.3], 8),  # 2-D: different curve per actuator
    ],
)
def test_log_prob_is_the_density_of_the_samples(
    squash: str, mean: list[float], std: list[float], k: list[float], x0: list[float], n_bins: int
) -> None:
    dist = distribution(mean, std, k, x0, squash)
    edges = th.linspace(-1.0, 1.0, n_bins + 1, dtype=th.float64)
    expected = bin_masses(dist, edges, points_per_bin=200 if len(mean) == 1 else 30)
    # exp(log_prob) integrates to one (no sampling involved).
    assert expected.sum().item() == pytest.approx(1.0, abs=2e-3)
    observed = empirical_masses(sample(dist, N_SAMPLES), n_bins)
    heavy = expected > 0.01
    assert heavy.sum() >= 8
    relative = ((observed - expected).abs() / expected)[heavy]
    assert relative.max().item() < 0.01, relative
    # The CDF along each axis: a few times the sampling error sqrt(p (1 - p) / N) <= 2.5e-4.
    for d in range(len(mean)):
        axes = tuple(i for i in range(len(mean)) if i != d)
        cdf_expected = (expected.sum(dim=axes) if axes else expected).cumsum(0)
        cdf_observed = (observed.sum(dim=axes) if axes else observed).cumsum(0)
        assert (cdf_expected - cdf_observed).abs().max().item() < 2e-3


@pytest.mark.parametrize("squash", SQUASHES)
def test_jacobian_matches_autograd(squash: str) -> None:
    th.manual_seed(1)
    # |z| < ~10: beyond, autograd's 1 - tanh(z)^2 itself loses digits to cancellation (the test's reference).
    u = (th.randn(64, 3, dtype=th.float64) * 0.7).requires_grad_(True)
    k = th.rand(64, 3, dtype=th.float64) * 3 + 0.1
    x0 = th.randn(64, 3, dtype=th.float64)
    (derivative,) = th.autograd.grad(squash_actions(u, k, x0, squash).sum(), u)
    th.testing.assert_close(log_abs_det_jacobian(u, k, x0, squash), derivative.log())


@pytest.mark.parametrize("squash", SQUASHES)
def test_exact_and_finite_when_actions_saturate(squash: str) -> None:
    """With ``|k (u - x0)|`` up to ~100 most actions round to +-1 in float32; the log-prob stays exact."""
    dist = ParamSquashedGaussianDistribution(2, squash)
    th.manual_seed(2)
    mean, log_std = th.randn(512, 2) * 3, th.full((512, 2), 0.5)
    k, x0 = th.full((512, 2), 20.0), th.zeros(512, 2)
    actions, log_prob = dist.log_prob_from_params(mean, log_std, k, x0)
    assert (actions.abs() == 1.0).float().mean() > 0.5
    assert th.isfinite(log_prob).all()
    u = dist.gaussian_actions.double()  # type: ignore[union-attr]
    z = k.double() * (u - x0.double())
    if squash == "sigmoid":
        z = z / 2  # 2 sigmoid(z) - 1 = tanh(z / 2), derivative k / 2 (1 - a^2)
    log_derivative = th.log(k.double()) - 2 * th.log(th.cosh(z)) - (math.log(2) if squash == "sigmoid" else 0.0)
    gaussian = th.distributions.Normal(mean.double(), log_std.double().exp()).log_prob(u)
    reference = (gaussian - log_derivative).sum(dim=1)
    th.testing.assert_close(log_prob.double(), reference, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("squash", SQUASHES)
def test_log_prob_without_gaussian_actions_inverts_the_squash(squash: str) -> None:
    dist = ParamSquashedGaussianDistribution(3, squash)
    th.manual_seed(3)
    mean, log_std = th.randn(256, 3) * 0.5, th.full((256, 3), -0.5)
    k, x0 = th.rand(256, 3) * 2 + 0.5, th.randn(256, 3) * 0.3
    actions, log_prob = dist.log_prob_from_params(mean, log_std, k, x0)
    inside = (actions.abs() < 0.999).all(dim=1)  # away from saturation, where float32 keeps u recoverable
    assert inside.float().mean() > 0.8
    u = unsquash_actions(actions, k, x0, squash)
    th.testing.assert_close(u[inside], dist.gaussian_actions[inside], rtol=1e-4, atol=1e-4)  # type: ignore[index]
    th.testing.assert_close(dist.log_prob(actions)[inside], log_prob[inside], rtol=1e-4, atol=1e-3)


def test_mode_is_the_deterministic_head() -> None:
    dist = ParamSquashedGaussianDistribution(2, "tanh")
    mean, k, x0 = th.tensor([[0.5, -1.0]]), th.tensor([[2.0, 0.5]]), th.tensor([[0.1, -0.2]])
    actions = dist.actions_from_params(mean, th.zeros(1, 2), k, x0, deterministic=True)
    th.testing.assert_close(actions, th.tanh(k * (mean - x0)))
    assert dist.entropy() is None


def test_without_k_and_x0_it_is_tanh_of_u() -> None:
    dist = ParamSquashedGaussianDistribution(2)
    th.manual_seed(4)
    actions = dist.actions_from_params(th.randn(8, 2), th.zeros(8, 2))
    assert th.equal(actions, th.tanh(dist.gaussian_actions))  # type: ignore[arg-type]


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"squash must be one of \('tanh', 'sigmoid'\)"):
        ParamSquashedGaussianDistribution(2, "relu")
    with pytest.raises(ValueError, match="must not squash"):
        ParamSquashedGaussianDistribution(2, gaussian=StateDependentNoiseDistribution(2, squash_output=True))
    sde = ParamSquashedGaussianDistribution(2, gaussian=StateDependentNoiseDistribution(2))
    with pytest.raises(ValueError, match="latent_sde is required"):
        sde.proba_distribution(th.zeros(1, 2), th.zeros(3, 2))
