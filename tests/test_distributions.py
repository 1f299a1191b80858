"""Gaussian outputs against torch.distributions, positive-definiteness and extreme inputs."""

import math

import pytest
import torch
from torch.distributions import MultivariateNormal

from trajpool.models import distributions as dist

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: one intra-op thread for tiny tensors


def _rand_raw(n: int, p: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, p, generator=g, dtype=torch.float64)


def test_bivariate_matches_sigma_rho_covariance_and_torch_log_prob():
    raw = _rand_raw(500, 5, 0)
    scale = torch.tensor([1.0, 10.0], dtype=torch.float64)
    offset = torch.tensor([0.5, -2.0], dtype=torch.float64)
    mean, tril = dist.bivariate_from_raw(raw, scale, offset)
    s1, s2 = torch.exp(raw[:, 2]) * 1.0, torch.exp(raw[:, 3]) * 10.0
    rho = torch.tanh(raw[:, 4]) * dist.RHO_MAX
    cov = torch.stack((torch.stack((s1 * s1, rho * s1 * s2), -1), torch.stack((rho * s1 * s2, s2 * s2), -1)), -2)
    assert torch.allclose(mean, raw[:, :2] * scale + offset)
    assert torch.allclose(tril @ tril.transpose(-1, -2), cov, rtol=1e-10, atol=1e-12)
    x = mean + torch.randn(500, 2, dtype=torch.float64) * 3
    ref = MultivariateNormal(mean, covariance_matrix=cov).log_prob(x)
    assert torch.allclose(dist.log_prob(x, mean, tril), ref, rtol=1e-9, atol=1e-9)


def test_trivariate_log_prob_matches_torch_with_same_covariance():
    raw = _rand_raw(400, 9, 1)
    scale = torch.tensor([10.0, 0.1, 1.0], dtype=torch.float64)
    mean, tril = dist.trivariate_from_raw(raw, scale)
    assert torch.equal(tril, torch.tril(tril)) and (torch.diagonal(tril, dim1=-2, dim2=-1) > 0).all()
    cov = tril @ tril.transpose(-1, -2)
    assert (torch.linalg.eigvalsh(cov) > 0).all()
    x = mean + torch.randn(400, 3, dtype=torch.float64)
    ref = MultivariateNormal(mean, covariance_matrix=cov).log_prob(x)
    assert torch.allclose(dist.log_prob(x, mean, tril), ref, rtol=1e-8, atol=1e-8)
    # the marginal of (r, φ) is the top-left block of Σ
    m2, t2 = dist.marginal(mean, tril, 2)
    ref2 = MultivariateNormal(mean[:, :2], covariance_matrix=cov[:, :2, :2]).log_prob(x[:, :2])
    assert torch.allclose(dist.log_prob(x[:, :2], m2, t2), ref2, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("p,d", [(5, 2), (9, 3)])
def test_extreme_raw_outputs_give_finite_pd_covariances_and_log_probs(p, d):
    raw = torch.tensor([[1e30] * p, [-1e30] * p, [1e4, -1e4] * (p // 2) + [7.0], [0.0] * p])
    raw.requires_grad_(True)
    mean, tril = dist.from_raw(raw, d)
    cov = tril @ tril.transpose(-1, -2)
    assert torch.isfinite(tril).all() and torch.isfinite(cov).all()
    assert (torch.diagonal(tril, dim1=-2, dim2=-1) > 0).all()  # Σ = L Lᵀ positive-definite
    lp = dist.log_prob(torch.full((4, d), 300.0), mean, tril)
    assert torch.isfinite(lp).all()
    lp.sum().backward()
    assert torch.isfinite(raw.grad).all()


@pytest.mark.parametrize("p,d", [(5, 2), (9, 3)])
def test_samples_have_the_stated_mean_and_covariance(p, d):
    raw = _rand_raw(1, p, 3).float() * 0.5
    g = dist.Gaussian.from_raw(raw, d)
    s = g.sample(40000, generator=torch.Generator().manual_seed(0))  # (N, 1, D)
    emp_cov = torch.cov(s[:, 0].T)
    assert torch.allclose(s.mean(0), g.mean, atol=0.05)
    assert torch.allclose(emp_cov, g.covariance[0], rtol=0.05, atol=0.02)


def test_mixture_log_prob_is_log_sum_of_weighted_densities_and_survives_underflow():
    comp = torch.randn(4, 9, 25, dtype=torch.float64)
    logw = torch.log_softmax(torch.randn(4, 9, dtype=torch.float64), dim=1)
    manual = torch.log((torch.exp(comp) * torch.exp(logw).unsqueeze(-1)).sum(1))
    assert torch.allclose(dist.mixture_log_prob(comp, logw), manual)
    far = comp - 2000.0  # exp underflows to 0: a naive log-sum would give -inf
    assert torch.allclose(dist.mixture_log_prob(far, logw), manual - 2000.0)


def test_log_prob_constant_for_standard_normal():
    lp = dist.log_prob(torch.zeros(2), torch.zeros(2), torch.eye(2))
    assert lp.item() == pytest.approx(-math.log(2 * math.pi))
