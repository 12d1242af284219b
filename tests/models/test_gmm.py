from __future__ import annotations

import pytest
import torch

from ontrack.models.gmm import (
    GaussianHead,
    average_displacement,
    bivariate_nll,
    final_displacement,
)


def test_bivariate_nll_matches_torch_distribution() -> None:
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(5, 2, generator=g, dtype=torch.float64)
    scale = torch.rand(5, 2, generator=g, dtype=torch.float64) + 0.2
    rho = torch.rand(5, generator=g, dtype=torch.float64) * 1.8 - 0.9
    x = torch.randn(5, 2, generator=g, dtype=torch.float64)
    cov = torch.stack(
        [
            torch.stack([scale[:, 0] ** 2, rho * scale[:, 0] * scale[:, 1]], -1),
            torch.stack([rho * scale[:, 0] * scale[:, 1], scale[:, 1] ** 2], -1),
        ],
        -2,
    )
    ref = -torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(x)
    torch.testing.assert_close(bivariate_nll(mean, scale, rho, x), ref)


def test_displacements() -> None:
    traj = torch.zeros(1, 2, 3, 2)
    traj[0, 1, :, 0] = 1.0
    future = torch.zeros(1, 3, 2)
    future[0, :, 1] = torch.tensor([0.0, 1.0, 2.0])
    valid = torch.tensor([[True, True, False]])
    ade = average_displacement(traj, future, valid)
    torch.testing.assert_close(ade, torch.tensor([[0.5, (1.0 + 2**0.5) / 2]]))
    fde = final_displacement(traj, future, valid)
    torch.testing.assert_close(fde, torch.tensor([[1.0, 2**0.5]]))
    none = torch.zeros(1, 3, dtype=torch.bool)
    assert torch.all(average_displacement(traj, future, none) == 0)
    assert torch.all(final_displacement(traj, future, none) == 0)


@pytest.mark.parametrize("corr", [True, False])
def test_gaussian_head_ranges(corr: bool) -> None:
    head = GaussianHead(8, steps_per_token=5, hidden=8, predict_correlation=corr, min_scale=0.05)
    mu, sigma, rho = head(torch.randn(3, 2, 8) * 10)
    assert mu.shape == (3, 2, 5, 2) and sigma.shape == (3, 2, 5, 2) and rho.shape == (3, 2, 5)
    assert torch.all(sigma >= 0.05) and torch.all(rho.abs() < 1)
    if not corr:
        assert torch.all(rho == 0)


def test_gaussian_head_rejects_bad_correlation_bound() -> None:
    with pytest.raises(ValueError, match="max_correlation"):
        GaussianHead(4, max_correlation=1.0)
