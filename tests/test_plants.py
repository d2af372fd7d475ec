"""Plants against independent references: the Googol GLIP model, energy conservation, scipy's expm."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.linalg import expm

from torchrl_kdhp import make_plant

F64 = torch.float64

# The Googol GLIP linear model of the single-link pendulum: xdd = u, thetadd = 29.4 theta + 3 u.
GLIP_A = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 29.4, 0]], dtype=float)
GLIP_B = np.array([[0], [1], [0], [3]], dtype=float)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def test_cartpole_continuous_linearization_is_glip():
    plant = make_plant("cartpole")
    zero_x, zero_u = torch.zeros(4, dtype=F64), torch.zeros(1, dtype=F64)
    A, B = torch.func.jacrev(plant.derivative, argnums=(0, 1))(zero_x, zero_u)
    np.testing.assert_allclose(A.numpy(), GLIP_A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B.numpy(), GLIP_B, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 4])
def test_cartpole_jacobians_at_origin_match_zoh_of_glip(substeps):
    plant = make_plant("cartpole", substeps=substeps)
    F, G = plant.jacobians(torch.zeros(3, 4, dtype=F64), torch.zeros(3, 1, dtype=F64))
    Ad, Bd = zoh(GLIP_A, GLIP_B, 0.02)
    for i in range(3):
        np.testing.assert_allclose(F[i].numpy(), Ad, rtol=1e-3, atol=1e-9)
        np.testing.assert_allclose(G[i].numpy(), Bd, rtol=1e-3, atol=1e-9)


def test_cartpole_jacobians_match_finite_differences_away_from_origin():
    plant = make_plant("cartpole")
    gen = torch.Generator().manual_seed(0)
    x = 0.3 * torch.randn(5, 4, generator=gen, dtype=F64)
    u = torch.randn(5, 1, generator=gen, dtype=F64)
    F, G = plant.jacobians(x, u)
    eps = 1e-6
    for j in range(4):
        e = torch.zeros(4, dtype=F64)
        e[j] = eps
        fd = (plant(x + e, u) - plant(x - e, u)) / (2 * eps)
        torch.testing.assert_close(F[..., j], fd, rtol=1e-6, atol=1e-8)
    fd_u = (plant(x, u + eps) - plant(x, u - eps)) / (2 * eps)
    torch.testing.assert_close(G[..., 0], fd_u, rtol=1e-6, atol=1e-8)


def test_cartpole_conserves_pole_energy_without_input():
    plant = make_plant("cartpole", dt=0.001)
    x = torch.tensor([[0.0, 0.0, math.radians(60.0), 0.5]], dtype=F64)
    u = torch.zeros(1, 1, dtype=F64)
    e0 = plant.energy(x)
    for _ in range(1000):
        x = plant(x, u)
    assert abs(x[0, 2].item() - math.radians(60.0)) > 0.1  # it moved far
    torch.testing.assert_close(plant.energy(x), e0, rtol=1e-6, atol=0.0)


def test_double_cartpole_is_zoh_of_eq34():
    plant = make_plant("double_cartpole")
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[4, 1], A[4, 2], A[5, 1], A[5, 2] = 86.69, -21.62, -40.31, 39.45
    B = np.array([[0], [0], [0], [1], [6.64], [-0.088]])
    Ad, Bd = zoh(A, B, 0.02)
    F, G = plant.linearize()
    np.testing.assert_allclose(F.numpy(), Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(G.numpy(), Bd, rtol=1e-12, atol=1e-14)
    gen = torch.Generator().manual_seed(1)
    x, u = torch.randn(7, 6, generator=gen, dtype=F64), torch.randn(7, 1, generator=gen, dtype=F64)
    np.testing.assert_allclose(plant(x, u).numpy(), x.numpy() @ Ad.T + u.numpy() @ Bd.T, rtol=1e-12)


def test_costs_are_the_papers():
    x = torch.tensor([[0.3, 1.0, 0.2, 2.0]], dtype=F64)
    u = torch.tensor([[5.0]], dtype=F64)
    cost = make_plant("cartpole").cost(x, u)
    torch.testing.assert_close(cost, torch.tensor([0.25 * 0.2**2 + 0.25 * 0.3**2], dtype=F64))  # eq. (29)
    x2 = torch.tensor([[0.3, 0.1, -0.2, 1.0, 2.0, 3.0]], dtype=F64)
    cost2 = make_plant("double_cartpole").cost(x2, u)
    torch.testing.assert_close(cost2, torch.tensor([(0.1**2 + 0.2**2 + 0.3**2) / 4], dtype=F64))


def test_any_batch_shape():
    plant = make_plant("cartpole")
    x, u = torch.zeros(2, 3, 4, dtype=F64), torch.ones(2, 3, 1, dtype=F64)
    assert plant(x, u).shape == (2, 3, 4)
    F, G = plant.jacobians(x, u)
    assert F.shape == (2, 3, 4, 4) and G.shape == (2, 3, 4, 1)
    assert plant.cost(x, u).shape == (2, 3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.02}, "dt"),
        ({"pole_mass": -1.0}, "pole_mass"),
        ({"half_length": 0.0}, "half_length"),
        ({"substeps": 0}, "substeps"),
        ({"inertia": -1.0}, "inertia"),
    ],
)
def test_bad_plant_parameters(kwargs, field):
    with pytest.raises(ValueError, match=field):
        make_plant("cartpole", **kwargs)


def test_bad_plant_name_and_shapes():
    with pytest.raises(ValueError, match="plant name must be one of"):
        make_plant("acrobot")
    plant = make_plant("cartpole")
    with pytest.raises(ValueError, match=r"state must have shape \(\*batch, 4\)"):
        plant(torch.zeros(2, 3, dtype=F64), torch.zeros(2, 1, dtype=F64))
    with pytest.raises(ValueError, match=r"action must have shape \(\*batch, 1\)"):
        plant(torch.zeros(2, 4, dtype=F64), torch.zeros(2, 2, dtype=F64))
