"""Single-link inverted pendulum on a cart, eq. (28), with the Googol GLIP parameters (Sec. IV-A)."""
from __future__ import annotations

import math

import torch

from torchrl_kdhp.plants.model import PlantModel
from torchrl_kdhp.validation import positive, positive_int

DEG = math.pi / 180.0


class CartPole(PlantModel):
    """The paper's single-link pendulum; the input is the cart's commanded acceleration.

    Eq. (28) with the cart driven by an acceleration servo, so the cart obeys ``xdd = u`` (the cart mass
    and track friction act inside the servo loop and leave the model). The pole:
    ``(I + m l^2) thetadd = m g l sin(theta) + m l u cos(theta)``, ``theta`` the deviation from upright,
    signed so that the linearization at the origin is the Googol GLIP model
    ``xdd = u, thetadd = 29.4 theta + 3 u`` (for ``I = m l^2 / 3``). Integrated by RK4 with ``substeps``
    steps per control period ``dt``. State ``[x (m), xdot (m/s), theta (rad), thetadot (rad/s)]``,
    action ``[u (m/s^2)]``, cost eq. (29): ``0.25 theta^2 + 0.25 x^2``.

    Args:
        dt (float): control period in s. Default 0.02.
        substeps (int): RK4 steps per control period. Default 1.
        pole_mass (float): m in kg. Default 0.109.
        half_length (float): l, pivot to centre of mass, in m. Default 0.25.
        gravity (float): g in m/s^2. Default 9.8.
        inertia (float | None): pole inertia about its centre of mass in kg m^2; ``None`` gives
            the uniform rod's ``m l^2 / 3`` the GLIP model assumes.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_plant
        >>> plant = make_plant("cartpole")
        >>> x = torch.zeros(3, 4, dtype=torch.float64); u = torch.ones(3, 1, dtype=torch.float64)
        >>> plant(x, u).shape, [J.shape for J in plant.jacobians(x, u)]
        (torch.Size([3, 4]), [torch.Size([3, 4, 4]), torch.Size([3, 4, 1])])
    """

    state_dim = 4
    action_dim = 1
    angle_indices = (2,)
    position_index = 0
    velocity_index = 1

    def __init__(
        self,
        *,
        dt: float = 0.02,
        substeps: int = 1,
        pole_mass: float = 0.109,
        half_length: float = 0.25,
        gravity: float = 9.8,
        inertia: float | None = None,
    ) -> None:
        super().__init__(
            dt=dt,
            state_cost=(0.25, 0.0, 0.25, 0.0),  # eq. (29)
            action_cost=(0.0,),
            init_low=(-0.1, -0.05, -2 * DEG, -2 * DEG),  # Sec. IV-A
            init_high=(0.1, 0.05, 2 * DEG, 2 * DEG),
        )
        self.substeps = positive_int("substeps", substeps)
        self.pole_mass = positive("pole_mass", pole_mass)
        self.half_length = positive("half_length", half_length)
        self.gravity = positive("gravity", gravity)
        m, l = self.pole_mass, self.half_length
        ml2 = m * (l * l)  # l * l is l**2 rounded alike, but gives inf instead of raising when it overflows
        self.inertia = ml2 / 3 if inertia is None else positive("inertia", inertia)
        total = self.inertia + ml2
        if not math.isfinite(total) or not math.isfinite(m * l):
            culprit = "inertia" if not math.isfinite(self.inertia) else "half_length" if not math.isfinite(l * l) else "pole_mass"
            raise ValueError(f"{culprit} is too large: I + m l^2 overflows (l = {l!r} m, m = {m!r} kg, I = {self.inertia!r} kg m^2)")
        self._ml_over_J = m * l / total  # m l / (I + m l^2), 1/s^2 per m/s^2

    def derivative(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Continuous-time ``dx/dt`` of eq. (28) under acceleration input: ``(*batch, n)``."""
        xdot, theta, thetadot = x[..., 1], x[..., 2], x[..., 3]
        acc = u[..., 0]
        thetadd = self._ml_over_J * (self.gravity * torch.sin(theta) + acc * torch.cos(theta))
        return torch.stack((xdot, acc, thetadot, thetadd), dim=-1)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        h = self.dt / self.substeps
        for _ in range(self.substeps):  # classical RK4, u held over the period (zero-order hold)
            k1 = self.derivative(x, u)
            k2 = self.derivative(x + 0.5 * h * k1, u)
            k3 = self.derivative(x + 0.5 * h * k2, u)
            k4 = self.derivative(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def energy(self, x: torch.Tensor) -> torch.Tensor:
        """Pole energy ``(I + m l^2) thetadot^2 / 2 + m g l cos(theta)`` in J, conserved when ``u = 0``."""
        m, l = self.pole_mass, self.half_length
        return 0.5 * (self.inertia + m * l**2) * x[..., 3] ** 2 + m * self.gravity * l * torch.cos(x[..., 2])
