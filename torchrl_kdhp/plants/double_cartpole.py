"""Double-link inverted pendulum on a cart: the linear model of eq. (34), Sec. IV-C."""
from __future__ import annotations

import torch
from scipy.linalg import expm

from torchrl_kdhp.plants.cartpole import DEG
from torchrl_kdhp.plants.model import PlantModel

# eq. (34): state [x, theta1, theta2, xdot, theta1dot, theta2dot], input u = cart acceleration (m/s^2)
A_CONT = (
    (0.0, 0.0, 0.0, 1.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 86.69, -21.62, 0.0, 0.0, 0.0),
    (0.0, -40.31, 39.45, 0.0, 0.0, 0.0),
)
B_CONT = ((0.0,), (0.0,), (0.0,), (1.0,), (6.64,), (-0.088,))


def zoh_discretize(A: torch.Tensor, B: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact zero-order-hold discretization: ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``."""
    n, m = B.shape
    M = torch.zeros(n + m, n + m, dtype=torch.float64)
    M[:n, :n], M[:n, n:] = A, B
    E = torch.from_numpy(expm(M.numpy() * dt))
    return E[:n, :n].clone(), E[:n, n:].clone()


class DoubleCartPole(PlantModel):
    """The paper's double-link pendulum, eq. (34), discretized exactly (zero-order hold) at ``dt``.

    ``x' = Ad x + Bd u`` with ``(Ad, Bd)`` from the matrix exponential of eq. (34)'s ``(A, B)``.
    State ``[x (m), theta1, theta2 (rad), xdot (m/s), theta1dot, theta2dot (rad/s)]``, action the cart
    acceleration ``u (m/s^2)``, cost ``(theta1^2 + theta2^2 + x^2) / 4`` (Sec. IV-C).

    Args:
        dt (float): control period in s. Default 0.02.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_plant
        >>> plant = make_plant("double_cartpole")
        >>> plant(torch.zeros(2, 6, dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64)).shape
        torch.Size([2, 6])
    """

    state_dim = 6
    action_dim = 1
    angle_indices = (1, 2)
    position_index = 0
    velocity_index = 3

    def __init__(self, *, dt: float = 0.02) -> None:
        # The paper gives no initial distribution for the double link; we use the single link's ranges.
        super().__init__(
            dt=dt,
            state_cost=(0.25, 0.25, 0.25, 0.0, 0.0, 0.0),
            action_cost=(0.0,),
            init_low=(-0.1, -2 * DEG, -2 * DEG, -0.05, -2 * DEG, -2 * DEG),
            init_high=(0.1, 2 * DEG, 2 * DEG, 0.05, 2 * DEG, 2 * DEG),
        )
        A, B = torch.tensor(A_CONT, dtype=torch.float64), torch.tensor(B_CONT, dtype=torch.float64)
        self.register_buffer("A_cont", A)
        self.register_buffer("B_cont", B)
        Ad, Bd = zoh_discretize(A, B, self.dt)
        self.register_buffer("Ad", Ad)
        self.register_buffer("Bd", Bd)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x @ self.Ad.mT + u @ self.Bd.mT
