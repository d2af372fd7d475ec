"""An emulated "real plant": the nominal pendulum plus seeded imperfections.

The paper learns online on a physical rig whose dynamics its model does not capture, through noisy
sensors and actuators. :class:`RealPendulumEnv` emulates one: a hidden *true* plant (``env.true_plant``,
the nominal dynamics with mismatched parameters and friction) is driven through an imperfect actuator
(saturation, a delay of ``delay`` control periods, a first-order lag, acceleration noise), knocked by
random impulses, and observed through imperfect sensors (encoder quantization, velocities by finite
differences, additive noise). ``env.plant`` stays the learner's *nominal* model: the learners take their
Jacobians from it and never read ``env.true_plant``.

Why in the env and not TorchRL transforms: TorchRL 0.15 has no observation-noise, action-delay or lag
transform to reuse, and a transform would draw from the global RNG and keep its buffers outside the env's
per-element partial resets. Here each batch element (an independent run) has its own seeded streams and
its own actuator, delay and encoder buffers, reset on its own, so element ``i`` of an env seeded ``s``
behaves exactly like a one-element env seeded ``s + i`` (PendulumEnv's contract), and the hidden state
lives next to the dynamics that need it.

Signal path of one control period ``k`` (each stage is off by default and then leaves its input untouched):

1. ``u_k`` (the policy's commanded cart acceleration) is clipped to ``action_bound``;
2. delayed: the servo receives ``u_{k - delay}`` (zero before the run's reset);
3. lagged: the servo's realized acceleration ``a`` obeys ``tau da/dt = u - a``, discretized exactly at
   the sample times (``a_{k+1} = e^{-dt/tau} a_k + (1 - e^{-dt/tau}) u``), and the plant receives the
   period's mean ``u + (a_k - u) (tau/dt) (1 - e^{-dt/tau})`` held over the period, so the cart's velocity
   change over each period is exactly that of the continuous lag;
4. noisy: plus ``N(0, action_noise_std^2)``, drawn per period;
5. the true plant moves (friction inside, see :class:`RealCartPole`), then each pole's angular velocity
   takes a kick ``N(0, impulse_std^2)`` with probability ``impulse_rate * dt`` (an impulse disturbance);
6. measured: cart position and angles rounded to their encoder resolution, velocities the finite
   differences of those quantized positions over ``dt`` (when ``velocity_from_differences``), plus
   ``N(0, sensor_noise_std[j]^2)`` on component ``j``;
7. (not the rig: the controller's, when an :class:`Estimator` is given) the observation is a steady-state
   Kalman filter's estimate from the measured positions, the commands and the nominal model.

Failure (the rig's limit switches) is judged on the true state; the reward is ``-c(observation, u)``,
the cost a rig can compute from what it measures; the true state is also returned, as ``"true_state"``,
for evaluation (a policy must read ``"observation"`` only).

Friction under an acceleration input: the cart's servo realizes the commanded acceleration minus what
friction takes from it, ``xdd = a - cart_viscous xdot - cart_coulomb sign(xdot)`` (an imperfect servo
loop), and the poles feel that realized acceleration; the joints' friction acts on the joints' own
dynamics, ``thetadd += -joint_viscous thetadot - joint_coulomb sign(thetadot)``. All are given per unit
mass or inertia (accelerations), so the same numbers mean the same on both plants.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from importlib.resources import files

import numpy as np
import torch
from omegaconf import OmegaConf
from scipy.linalg import solve_discrete_are
from tensordict import TensorDictBase
from torchrl.data.tensor_specs import Unbounded

from torchrl_kdhp._compile import call_compiled
from torchrl_kdhp.envs.pendulum_env import PendulumEnv
from torchrl_kdhp.plants import CartPole, DoubleCartPole, PlantModel
from torchrl_kdhp.validation import BOOL, NON_NEGATIVE, NON_NEGATIVE_INT, NULL, POSITIVE, check, positive, sequence
from torchrl_kdhp.plants.double_cartpole import zoh_discretize

NOISE_BLOCK = 512  # control periods of noise drawn at once per element (amortizes the per-element loop)


def _friction(velocity: torch.Tensor, viscous: float, coulomb: float) -> torch.Tensor:
    """Friction deceleration ``-viscous v - coulomb sign(v)``: opposes the motion, 0 at rest."""
    return -viscous * velocity - coulomb * torch.sign(velocity)


class RealCartPole(CartPole):
    """The single-link pendulum of eq. (28) with cart and joint friction: the true plant of the emulated rig.

    ``xdd = u - cart_viscous xdot - cart_coulomb sign(xdot)`` (the acceleration servo realizes the command
    minus friction) and ``(I + m l^2) thetadd = m g l sin(theta) + m l xdd cos(theta)``, then
    ``thetadd -= joint_viscous thetadot + joint_coulomb sign(thetadot)``. Friction enters every RK4 stage.

    Keyword Args:
        cart_viscous (float): 1/s, (m/s^2 per m/s). Default 0.
        cart_coulomb (float): m/s^2. Default 0.
        joint_viscous (float): 1/s, (rad/s^2 per rad/s). Default 0.
        joint_coulomb (float): rad/s^2. Default 0.
        **kwargs: :class:`~torchrl_kdhp.plants.CartPole`'s (``pole_mass``, ``half_length``, ``inertia``, ...).

    Examples:
        >>> import torch
        >>> plant = RealCartPole(cart_viscous=0.5)
        >>> x = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)
        >>> bool(plant(x, torch.zeros(1, 1, dtype=torch.float64))[0, 1] < 1.0)
        True
    """

    angular_velocity_indices = (3,)
    mismatch_keys = ("pole_mass", "half_length", "inertia", "gravity")

    def __init__(
        self,
        *,
        cart_viscous: float = 0.0,
        cart_coulomb: float = 0.0,
        joint_viscous: float = 0.0,
        joint_coulomb: float = 0.0,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.cart_viscous, self.cart_coulomb = cart_viscous, cart_coulomb
        self.joint_viscous, self.joint_coulomb = joint_viscous, joint_coulomb
        self._frictionless = not any((cart_viscous, cart_coulomb, joint_viscous, joint_coulomb))

    @classmethod
    def like(cls, nominal: CartPole, mismatch: Mapping[str, float], **friction: float) -> RealCartPole:
        """The true plant for ``nominal``: its parameters, each one in ``mismatch`` replaced, plus friction."""
        params = dict(dt=nominal.dt, substeps=nominal.substeps, pole_mass=nominal.pole_mass,
                      half_length=nominal.half_length, gravity=nominal.gravity, inertia=nominal.inertia)  # fmt: skip
        return cls(**{**params, **mismatch}, **friction)

    def derivative(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self._frictionless:
            return super().derivative(x, u)
        acc = u + _friction(x[..., 1:2], self.cart_viscous, self.cart_coulomb)
        dx = super().derivative(x, acc)
        joint = _friction(x[..., 3], self.joint_viscous, self.joint_coulomb)
        return torch.cat((dx[..., :3], (dx[..., 3] + joint).unsqueeze(-1)), dim=-1)


class RealDoubleCartPole(DoubleCartPole):
    """The double-link model of eq. (34) with mismatched ``(A, B)`` and friction: the true plant of the rig.

    The pendulum rows of the continuous ``A`` (theta1dd, theta2dd on theta1, theta2) are scaled by
    ``A_scale`` and those of ``B`` by ``B_scale`` (relative parameter error, before the exact ZOH). The
    viscous terms are linear and enter ``A`` before the ZOH (exact): the cart's realized acceleration is
    ``u - cart_viscous xdot``, which drives the poles through ``B``; each joint gets
    ``-joint_viscous thetaidot``. Coulomb friction, ``-coulomb sign(v_k)`` with the velocity at the period's
    start, is held over the period as an extra input (through ``B`` for the cart, on the joint otherwise).

    Keyword Args:
        A_scale (float): relative scale of the continuous A's pendulum entries. Default 1.
        B_scale (float): relative scale of the continuous B's pendulum entries. Default 1.
        cart_viscous (float): 1/s. cart_coulomb (float): m/s^2. joint_viscous (float): 1/s.
        joint_coulomb (float): rad/s^2. All default 0.
        dt (float): control period in s. Default 0.02.

    Examples:
        >>> import torch
        >>> plant = RealDoubleCartPole(A_scale=1.1)
        >>> bool(plant.Ad[4, 1] > DoubleCartPole().Ad[4, 1])
        True
    """

    angular_velocity_indices = (4, 5)
    mismatch_keys = ("A_scale", "B_scale")

    def __init__(
        self,
        *,
        A_scale: float = 1.0,
        B_scale: float = 1.0,
        cart_viscous: float = 0.0,
        cart_coulomb: float = 0.0,
        joint_viscous: float = 0.0,
        joint_coulomb: float = 0.0,
        dt: float = 0.02,
    ) -> None:
        super().__init__(dt=dt)
        A_scale, B_scale = positive("A_scale", A_scale), positive("B_scale", B_scale)
        A, B = self.A_cont.clone(), self.B_cont.clone()
        A[4:] *= A_scale
        B[4:] *= B_scale
        A[:, 3] -= cart_viscous * B[:, 0]  # the realized cart acceleration u - b xdot drives every row of B
        A[4, 4] -= joint_viscous
        A[5, 5] -= joint_viscous
        self.A_cont.copy_(A)
        self.B_cont.copy_(B)
        Ad, Bd = zoh_discretize(A, B, self.dt)  # as the nominal's, so no mismatch and no friction is bitwise it
        self.Ad.copy_(Ad)
        self.Bd.copy_(Bd)
        # Coulomb inputs held over the period: [cart (through B), joint 1, joint 2]
        _, Bd_friction = zoh_discretize(A, torch.cat((B, torch.eye(6, dtype=B.dtype)[:, 4:]), dim=1), self.dt)
        self.register_buffer("Bd_friction", Bd_friction)
        self.register_buffer("coulomb", torch.tensor([cart_coulomb, joint_coulomb, joint_coulomb], dtype=B.dtype))
        self._coulomb = bool(cart_coulomb or joint_coulomb)

    @classmethod
    def like(cls, nominal: DoubleCartPole, mismatch: Mapping[str, float], **friction: float) -> RealDoubleCartPole:
        """The true plant for ``nominal``: its ``dt``, the ``mismatch`` scales, plus friction."""
        return cls(dt=nominal.dt, **mismatch, **friction)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        x_next = super().step(x, u)
        if not self._coulomb:
            return x_next
        f = -self.coulomb.to(x.dtype) * torch.sign(x[..., 3:6])
        return x_next + f @ self.Bd_friction.to(x.dtype).mT


TRUE_PLANTS: dict[type[PlantModel], type[PlantModel]] = {CartPole: RealCartPole, DoubleCartPole: RealDoubleCartPole}


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Imperfections:
    """The emulated rig's imperfections; every one is off by default (then the env is the nominal env).

    Args:
        mismatch (mapping): true-plant parameters that differ from the nominal model's. Single link:
            ``pole_mass`` (kg), ``half_length`` (m), ``inertia`` (kg m^2, about the centre of mass),
            ``gravity`` (m/s^2); any left out keep the nominal's value (note that under acceleration input
            the pole feels ``m l / (I + m l^2)``: with the rod's ``I = m l^2 / 3`` the mass cancels, so a mass
            error matters only with the inertia held). Double link: ``A_scale``, ``B_scale`` (relative).
        cart_viscous (float): cart friction per unit mass, 1/s (m/s^2 per m/s), ``>= 0``.
        cart_coulomb (float): cart dry friction per unit mass, m/s^2, ``>= 0``.
        joint_viscous (float): joint friction per unit inertia, 1/s (rad/s^2 per rad/s), ``>= 0``.
        joint_coulomb (float): joint dry friction per unit inertia, rad/s^2, ``>= 0``.
        actuator_tau (float | None): the servo's first-order time constant, s (bandwidth
            ``1 / (2 pi tau)`` Hz), ``> 0``; ``None``: an ideal servo.
        action_noise_std (float): realized-acceleration noise, m/s^2 per control period, ``>= 0``.
        sensor_noise_std (sequence of float | None): additive measurement noise per state component, in
            that component's unit (m, m/s, rad, rad/s), each ``>= 0``; ``None``: none.
        angle_resolution (float): encoder resolution of every pole angle, rad per count (e.g.
            ``2 pi / 2400``), ``>= 0``; 0: not quantized.
        position_resolution (float): cart encoder resolution, m per count, ``>= 0``; 0: not quantized.
        velocity_from_differences (bool): measure velocities as ``(q_k - q_{k-1}) / dt`` of the quantized
            positions instead of reading them. Default False.
        delay (int): control periods between a command and the servo receiving it, ``>= 0``.
        impulse_rate (float): mean impulse disturbances per second, ``>= 0`` (probability per period
            ``impulse_rate * dt``, at most 1).
        impulse_std (float): each impulse's jump of every pole's angular velocity, rad/s (std), ``>= 0``.

    Examples:
        >>> Imperfections(delay=1).delay
        1
        >>> Imperfections(delay=-1)
        Traceback (most recent call last):
        ...
        ValueError: delay must be an integer >= 0, got -1
    """

    mismatch: Mapping[str, float] = field(default_factory=dict)
    cart_viscous: float = 0.0
    cart_coulomb: float = 0.0
    joint_viscous: float = 0.0
    joint_coulomb: float = 0.0
    actuator_tau: float | None = None
    action_noise_std: float = 0.0
    sensor_noise_std: Sequence[float] | None = None
    angle_resolution: float = 0.0
    position_resolution: float = 0.0
    velocity_from_differences: bool = False
    delay: int = 0
    impulse_rate: float = 0.0
    impulse_std: float = 0.0

    def __post_init__(self) -> None:
        nonneg = ("cart_viscous", "cart_coulomb", "joint_viscous", "joint_coulomb", "action_noise_std",
                  "angle_resolution", "position_resolution", "impulse_rate", "impulse_std")  # fmt: skip
        for name in nonneg:
            check(name, getattr(self, name), NON_NEGATIVE)
        check("actuator_tau", self.actuator_tau, NULL | replace(POSITIVE, allowed="a number > 0 (s)"))
        check("delay", self.delay, NON_NEGATIVE_INT)
        check("velocity_from_differences", self.velocity_from_differences, BOOL)
        std = self.sensor_noise_std
        if std is not None:
            check("sensor_noise_std", std, NULL | sequence(NON_NEGATIVE))
            object.__setattr__(self, "sensor_noise_std", tuple(float(s) for s in std))
        for k, v in dict(self.mismatch).items():
            if not isinstance(k, str):
                raise ValueError(f"mismatch must map parameter names (str) to numbers, got the key {k!r}")
            if not _finite(v):
                raise ValueError(f"mismatch.{k} must be a finite number (the true plant's value), got {v!r}")
        object.__setattr__(self, "mismatch", dict(self.mismatch))

    @classmethod
    def from_dict(cls, values: Mapping) -> Imperfections:
        """From a config block (e.g. a Hydra ``env.real``); an unknown key raises ``ValueError``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{unknown[0]} is not an imperfection; allowed: {sorted(known)}")
        return cls(**dict(values))

    @property
    def stochastic(self) -> bool:
        """Whether any imperfection draws random numbers."""
        return bool(self.action_noise_std or self.impulse_rate or any(self.sensor_noise_std or ()))

    def friction(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in ("cart_viscous", "cart_coulomb", "joint_viscous", "joint_coulomb")}


def make_true_plant(nominal: PlantModel, imperfections: Imperfections) -> PlantModel:
    """A separate true plant for ``nominal``: its class's real twin with the mismatch and friction applied."""
    cls = TRUE_PLANTS.get(type(nominal))
    if cls is None:
        raise ValueError(f"no real-plant emulation for {type(nominal).__name__}; known: {[c.__name__ for c in TRUE_PLANTS]}")
    unknown = sorted(set(imperfections.mismatch) - set(cls.mismatch_keys))
    if unknown:
        raise ValueError(f"mismatch.{unknown[0]} is not a parameter of {type(nominal).__name__}; allowed: {list(cls.mismatch_keys)}")
    try:
        return cls.like(nominal, imperfections.mismatch, **imperfections.friction())
    except ValueError as err:  # a bad mismatch value: name it as the config field it came from
        raise ValueError(f"mismatch.{err}" if str(err).split()[0] in imperfections.mismatch else str(err)) from None


@dataclass(frozen=True)
class Estimator:
    """The controller's state estimator on a rig: a steady-state Kalman filter on the nominal model.

    Not part of the rig: what a controller on it may run between the encoders and the policy, reading only
    the nominal model, the commands it sent and the measured positions. Each period it predicts the state
    from its last estimate ``x_hat`` and the clipped command ``u`` with the nominal model,
    ``x_pred = f(x_hat, u)`` (``env.plant.step``), and corrects it with the measured positions ``y`` (cart
    position and angles: the encoders, after their quantization and noise), ``x_hat' = x_pred + L (y - C
    x_pred)``; the measured velocities (finite differences on the preset rigs) are not read. ``L`` is the
    steady-state Kalman gain of the nominal model's linearization at the origin ``(A, B)``, with measurement
    noise ``diag(measurement_std^2)`` and two white process noises for what the estimator does not model,
    each held over a period: an error in the cart's realized acceleration, which the poles feel too
    (``process_std`` through ``B``: the servo's lag and noise, cart friction), and an acceleration on each
    joint alone (``joint_std`` through ``g_j``, ``dt^2 / 2`` on angle ``j`` and ``dt`` on its velocity: the
    discrete white-noise acceleration model; the mismatch of the poles' dynamics, joint friction,
    impulses): ``Q = process_std^2 B B^T + joint_std^2 sum_j g_j g_j^T``. With ``actuator_tau`` it also
    models a first-order servo of that time constant: it keeps its own estimate of the servo's realized
    acceleration, driven by the commands alone (the rig's servo state stays hidden), and predicts with the
    period's mean of it instead of the command (the rig's own lag formula, :func:`_servo_lag`); the gain is
    unchanged. It models no delay. At a reset the estimate is the rig's measurement and its servo at rest.

    Args:
        process_std (float): the error of the cart's realized acceleration per control period, m/s^2, ``> 0``
            (default 0.3). Larger trusts the encoders more, smaller the model.
        joint_std (float): each joint's unmodelled angular acceleration per control period, rad/s^2, ``>= 0``
            (default 0).
        measurement_std (sequence of float | None): each measured position's noise (cart, m; each angle,
            rad), each ``> 0``; ``None``: the rig's encoders, ``sqrt(resolution^2 / 12 + sensor_noise_std^2)``
            per position (a quantization's variance and the readout noise; a rig without either gets 1e-6).
        actuator_tau (float | None): the servo's time constant the estimator assumes, s, ``> 0``; ``None``
            (default): an ideal servo, the prediction uses the command itself.

    Examples:
        >>> Estimator().process_std
        0.3
        >>> Estimator(process_std=0)
        Traceback (most recent call last):
        ...
        ValueError: process_std must be a number > 0 (m/s^2), got 0
    """

    process_std: float = 0.3
    joint_std: float = 0.0
    measurement_std: Sequence[float] | None = None
    actuator_tau: float | None = None

    KINDS = (None, "kalman")  # a config block's kind: null (no estimator) or this filter

    def __post_init__(self) -> None:
        check("process_std", self.process_std, replace(POSITIVE, allowed="a number > 0 (m/s^2)"))
        check("joint_std", self.joint_std, replace(NON_NEGATIVE, allowed="a number >= 0 (rad/s^2)"))
        if self.measurement_std is not None:
            check("measurement_std", list(self.measurement_std), sequence(POSITIVE))
            object.__setattr__(self, "measurement_std", tuple(float(s) for s in self.measurement_std))
        check("actuator_tau", self.actuator_tau, NULL | replace(POSITIVE, allowed="a number > 0 (s)"))

    @classmethod
    def from_dict(cls, values: Mapping) -> Estimator | None:
        """From a config block (a Hydra ``env.estimator``: ``kind`` null or ``kalman``, then the fields); None
        when ``kind`` is null. An unknown key or kind raises ``ValueError``."""
        values = dict(values)
        kind = values.pop("kind", None)
        if kind not in cls.KINDS:
            raise ValueError(f"kind must be one of {list(cls.KINDS)}, got {kind!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{unknown[0]} is not an estimator setting; allowed: {['kind', *sorted(known)]}")
        return None if kind is None else cls(**values)

    def gain(
        self, plant: PlantModel, positions: Sequence[int], velocities: Sequence[int], encoder_std: Sequence[float]
    ) -> torch.Tensor:
        """The steady-state Kalman gain ``L (n, p)`` for the measured ``positions`` of ``plant``'s state (the
        cart's first, then the angles; their ``velocities`` in the same order), ``encoder_std`` the rig's
        per-position noise (used when ``measurement_std`` is None)."""
        A, B = (t.detach().to(torch.float64).cpu().numpy() for t in plant.linearize())
        n, p = A.shape[0], len(positions)
        std = self.measurement_std if self.measurement_std is not None else [s if s > 0 else 1e-6 for s in encoder_std]
        if len(std) != p:
            raise ValueError(f"measurement_std must have {p} entries (one per measured position), got {len(std)}")
        C = np.zeros((p, n))
        C[np.arange(p), list(positions)] = 1.0
        R = np.diag(np.square(std))
        G = np.zeros((n, p - 1))  # one unmodelled angular acceleration per joint, held over the period
        G[list(positions[1:]), np.arange(p - 1)] = plant.dt**2 / 2
        G[list(velocities[1:]), np.arange(p - 1)] = plant.dt
        Q = self.process_std**2 * B @ B.T + self.joint_std**2 * G @ G.T
        P = solve_discrete_are(A.T, C.T, Q, R)  # the prediction's covariance
        L = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        return torch.as_tensor(L, dtype=plant.Q.dtype, device=plant.Q.device)


def _servo_lag(u: torch.Tensor, act: torch.Tensor, tau: float, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """A first-order servo of time constant ``tau`` under the command ``u`` held for one period ``dt``, from
    its realized acceleration ``act``: the period's exact mean of the realized acceleration (what the plant
    receives) and its value at the period's end, ``act' = e^(-dt/tau) act + (1 - e^(-dt/tau)) u``."""
    decay = math.exp(-dt / tau)
    mean = u + (act - u) * (tau / dt) * (1.0 - decay)
    return mean, decay * act + (1.0 - decay) * u


class RealPendulumEnv(PendulumEnv):
    """PendulumEnv on an emulated rig: a hidden true plant behind an imperfect actuator and sensors.

    ``env.plant`` is the nominal model (what learners and LQR read); ``env.true_plant`` is a separate
    :class:`~torchrl_kdhp.plants.PlantModel` holding the true dynamics (mismatch, friction). The env keeps
    the true state, the servo's lag state, the delay line and the encoders' last readings per element; the
    module docstring gives the signal path. Random draws (action and sensor noise, impulses) come from a
    second generator per element, seeded from the element's seed, in blocks of ``NOISE_BLOCK`` periods with
    a fixed layout, so turning one imperfection on or off leaves the others' draws unchanged.

    Keys: PendulumEnv's, with ``"observation"`` the measured state (with an ``estimator``, its estimate) and
    ``"true_state"`` the hidden state.

    Args:
        plant (PlantModel): the nominal model.

    Keyword Args:
        imperfections (Imperfections): the rig. Default: all off (the nominal env, bitwise).
        estimator (Estimator | None): the controller's state estimator between the rig's encoders and the
            observation (:class:`Estimator`); None (default): the observation is the rig's measurement.
        **kwargs: :class:`PendulumEnv`'s (``batch_size``, ``action_bound``, ``seed``, ...).

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> env = make_env("cartpole_real", batch_size=[4], seed=0)
        >>> td = env.rollout(3)
        >>> td["observation"].shape, env.true_plant is env.plant
        (torch.Size([4, 3, 4]), False)
    """

    def __init__(
        self, plant: PlantModel, *, imperfections: Imperfections | None = None, estimator: Estimator | None = None, **kwargs
    ) -> None:
        imp = Imperfections() if imperfections is None else imperfections
        if not isinstance(imp, Imperfections):
            raise TypeError(f"imperfections must be an Imperfections, got {type(imp).__name__}")
        if estimator is not None and not isinstance(estimator, Estimator):
            raise TypeError(f"estimator must be an Estimator or None, got {type(estimator).__name__}")
        self.imperfections = imp
        self.estimator = estimator
        true_plant = make_true_plant(plant, imp)
        n = plant.state_dim
        if imp.sensor_noise_std is not None and len(imp.sensor_noise_std) != n:
            raise ValueError(f"sensor_noise_std must have {n} entries (one per state component), got {len(imp.sensor_noise_std)}")
        if imp.impulse_rate * plant.dt > 1:
            raise ValueError(f"impulse_rate must be <= 1/dt = {1 / plant.dt:g} per s, got {imp.impulse_rate}")
        self._noise_generators: list[torch.Generator] = []
        self._noise_source: torch.Tensor | None = None  # each element's first element of the same seed, if any repeats
        super().__init__(plant, **kwargs)  # calls set_seed when seeded, which seeds the noise generators too
        dtype, dev, B = self.dtype, self.device, self.batch_size
        self.true_plant = true_plant.to(dtype=dtype, device=dev)
        self.observation_spec["true_state"] = Unbounded(shape=(*B, n), dtype=dtype, device=dev)
        pos = [plant.position_index, *plant.angle_indices]
        self._pos = pos
        self._vel = [plant.velocity_index, *true_plant.angular_velocity_indices]
        res = [imp.position_resolution] + [imp.angle_resolution] * len(plant.angle_indices)
        self._resolution = torch.tensor(res, dtype=dtype, device=dev)
        std = imp.sensor_noise_std or (0.0,) * n
        self._sensor_std = torch.tensor(std, dtype=dtype, device=dev)
        self._gain = None  # the estimator's Kalman gain (n, positions)
        if estimator is not None:
            encoder = [math.sqrt(r * r / 12 + std[j] ** 2) for r, j in zip(res, pos, strict=True)]
            self._gain = estimator.gain(self.plant, pos, self._vel, encoder).to(dtype=dtype, device=dev)
        m = plant.action_dim
        self._act = torch.zeros(*B, m, dtype=dtype, device=dev)  # the servo's realized acceleration
        self._act_hat = torch.zeros(*B, m, dtype=dtype, device=dev)  # the estimator's servo (its actuator_tau)
        self._delay_line = torch.zeros(*B, imp.delay, m, dtype=dtype, device=dev)  # oldest command first
        self._last_pos = torch.zeros(*B, len(pos), dtype=dtype, device=dev)  # quantized, for differences
        self._obs = torch.zeros(*B, n, dtype=dtype, device=dev)  # the latest measurement
        self._block_width = m + n + len(plant.angle_indices)  # normals: [action | sensor | impulses]
        self._block = torch.zeros(*B, NOISE_BLOCK, self._block_width + 1, dtype=dtype, device=dev)
        self._block_pos = NOISE_BLOCK
        self._block_start: list[torch.Tensor] = []
        if not self._noise_generators:
            self._noise_generators = [torch.Generator(device=dev) for _ in self._generators]

    # -- seeding ---------------------------------------------------------------------------------------
    def seed_elements(self, seeds: Sequence[int]) -> None:
        """Seed each element on its own; elements given the same seed share one noise generator (their
        streams are the same anyway: every element draws one row per period), which draws once per block
        for all of them (a frozen test's replica has one stream per test state, for every run)."""
        super().seed_elements(seeds)
        dev, shared = self.device, {}
        for s in seeds:
            shared.setdefault(int(s), torch.Generator(device=dev).manual_seed(int(s) * 1_000_003 + 7))
        self._noise_generators = [shared[int(s)] for s in seeds]
        first = {int(s): i for i, s in reversed(list(enumerate(seeds)))}  # each seed's first element
        self._noise_source = None if len(first) == len(seeds) else torch.tensor([first[int(s)] for s in seeds], device=dev)
        self._block_pos = NOISE_BLOCK  # redraw from the new streams at the next step

    def rng_state(self) -> list[torch.Tensor]:
        """Initial-state generators, then the noise generators at the current block's start, then its position."""
        starts = self._block_start or [g.get_state() for g in self._noise_generators]
        return [*super().rng_state(), *starts, torch.tensor(self._block_pos)]

    def set_rng_state(self, states: Sequence[torch.Tensor]) -> None:
        k = len(self._generators)
        if len(states) != 2 * k + 1:
            raise ValueError(f"expected {2 * k + 1} generator states, got {len(states)}")
        super().set_rng_state(states[:k])
        if self._noise_source is not None:  # the given states need not repeat where the seeds did
            self._noise_generators = [torch.Generator(device=self.device) for _ in self._noise_generators]
            self._noise_source = None
        for g, s in zip(self._noise_generators, states[k : 2 * k]):
            g.set_state(s)
        pos = int(states[-1])
        self._block_pos = NOISE_BLOCK
        if pos < NOISE_BLOCK:
            self._refill()
            self._block_pos = pos

    def _refill(self) -> None:
        self._block_start = [g.get_state() for g in self._noise_generators]
        flat = self._block.view(-1, NOISE_BLOCK, self._block_width + 1)
        source = self._noise_source
        firsts = range(len(self._noise_generators)) if source is None else sorted(set(source.tolist()))
        for i in firsts:  # a shared generator draws once, for its first element
            g = self._noise_generators[i]
            flat[i, :, :-1] = torch.randn(NOISE_BLOCK, self._block_width, generator=g, dtype=self.dtype, device=self.device)
            flat[i, :, -1] = torch.rand(NOISE_BLOCK, generator=g, dtype=self.dtype, device=self.device)
        if source is not None:
            flat.copy_(flat[source])
        self._block_pos = 0

    def _draw(self) -> torch.Tensor:
        """This period's row of draws, ``(*B, width + 1)``: normals, then one uniform."""
        if self._block_pos >= NOISE_BLOCK:
            self._refill()
        row = self._block[..., self._block_pos, :]
        self._block_pos += 1
        return row

    # -- sensors ---------------------------------------------------------------------------------------
    def _quantize(self, positions: torch.Tensor) -> torch.Tensor:
        res = self._resolution
        return torch.where(res > 0, torch.round(positions / torch.where(res > 0, res, 1.0)) * res, positions)

    def _measure(self, x: torch.Tensor, last_pos: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        """The measured state of true ``x (*B, n)``, given the previous quantized positions."""
        q = self._quantize(x[..., self._pos])
        obs = x.clone()
        obs[..., self._pos] = q
        if self.imperfections.velocity_from_differences:
            obs[..., self._vel] = (q - last_pos) / self.plant.dt
        if noise is not None:
            obs = obs + self._sensor_std * noise
        return obs

    # -- TorchRL ---------------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        out = super()._reset(tensordict, **kwargs)  # draws or sets the true state of the masked elements
        B, imp = self.batch_size, self.imperfections
        mask = torch.ones(B, dtype=torch.bool, device=self.device)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(B)
        x = self._state
        col = mask.unsqueeze(-1)
        self._act = torch.where(col, 0.0, self._act)
        self._act_hat = torch.where(col, 0.0, self._act_hat)
        self._delay_line = torch.where(col.unsqueeze(-1), 0.0, self._delay_line)
        # the encoders' previous reading: as if the initial velocity had held for one period
        before = self._quantize(x[..., self._pos] - self.plant.dt * x[..., self._vel])
        self._last_pos = torch.where(col, before, self._last_pos)
        noise = None
        if imp.sensor_noise_std is not None and any(imp.sensor_noise_std):
            noise = torch.zeros_like(x)
            flat = noise.view(-1, x.shape[-1])
            for i in mask.reshape(-1).nonzero().flatten().tolist():
                flat[i] = torch.randn(x.shape[-1], generator=self._generators[i], dtype=self.dtype, device=self.device)
        self._obs = torch.where(col, self._measure(x, self._last_pos, noise), self._obs)
        self._last_pos = torch.where(col, self._quantize(x[..., self._pos]), self._last_pos)
        out["observation"] = self._obs.clone()
        out["true_state"] = x.clone()
        return out

    def _actuate(
        self, u: torch.Tensor, act: torch.Tensor, line: torch.Tensor, noise: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The acceleration the true plant receives over this period for the clipped command ``u``, given
        the servo's realized acceleration ``act`` and the delay ``line``; and their next values."""
        imp, dt = self.imperfections, self.plant.dt
        if imp.delay:
            line = torch.cat((line, u.detach().unsqueeze(-2)), dim=-2)
            u, line = line[..., 0, :], line[..., 1:, :]
        if imp.actuator_tau is not None:
            u, act = _servo_lag(u, act, imp.actuator_tau, dt)
            act = act.detach()
        if noise is not None and imp.action_noise_std:
            u = u + imp.action_noise_std * noise
        return u, act, line

    def _dynamics(self, x, obs, u, act, act_hat, line, last_pos, draws):
        """One control period of the rig as a function of tensors (the module docstring's signal path), so
        that it can be compiled: from the true state ``x``, the measurement ``obs`` the command ``u`` was
        computed from, the servo's ``act``, the estimator's servo ``act_hat``, the delay ``line``, the
        encoders' ``last_pos`` and this period's ``draws`` (None: a rig without noise), ``(x_next, measured,
        act, act_hat, line, last_pos, cost, failed)``. It reads only the rig's constants (its plants,
        imperfections, limits, the estimator and its gain), never its per-element state. With an estimator,
        ``obs`` is its last estimate and ``measured`` its next."""
        imp, m, n = self.imperfections, self.plant.action_dim, self.plant.state_dim
        u = u.clamp(-self.action_bound, self.action_bound)
        a, act, line = self._actuate(u, act, line, None if draws is None else draws[..., :m])
        x_next = self.true_plant.step(x, a)
        if draws is not None and imp.impulse_rate:
            hit = draws[..., -1:] < imp.impulse_rate * self.plant.dt
            kick = torch.zeros_like(x_next)
            kick[..., self._vel[1:]] = torch.where(hit, imp.impulse_std * draws[..., m + n : -1], 0.0)
            x_next = x_next + kick
        sensor = None if draws is None or imp.sensor_noise_std is None else draws[..., m : m + n]
        measured = self._measure(x_next, last_pos, sensor)
        last_pos = self._quantize(x_next[..., self._pos]).detach()
        if self._gain is not None:  # the estimator: the nominal model's prediction from obs, corrected by the encoders
            applied, tau = u, self.estimator.actuator_tau
            if tau is not None:  # its own servo model, driven by the commands
                applied, act_hat = _servo_lag(u, act_hat, tau, self.plant.dt)
                act_hat = act_hat.detach()
            predicted = self.plant.step(obs, applied)
            measured = predicted + (measured[..., self._pos] - predicted[..., self._pos]) @ self._gain.mT
        return x_next, measured, act, act_hat, line, last_pos, self.plant.cost(obs, u), self.failed(x_next)

    def _advance(self, obs: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Draw this period's noise and run :meth:`_dynamics` from the rig's state (compiled after
        :meth:`compile_dynamics`, unless a gradient is asked for); keep the next state. Returns ``(x_next,
        measured, cost, failed)``."""
        draws = self._draw() if self.imperfections.stochastic else None
        args = (self._state, obs, u, self._act, self._act_hat, self._delay_line, self._last_pos, draws)
        if self._compiled_dynamics is not None and not (torch.is_grad_enabled() and (obs.requires_grad or u.requires_grad)):
            out = call_compiled(self, "_compiled_dynamics", self._dynamics, *args)
        else:
            out = self._dynamics(*args)
        x_next, measured, self._act, self._act_hat, self._delay_line, self._last_pos, cost, failed = out
        self._state, self._obs = x_next.detach(), measured.detach()
        return x_next, measured, cost, failed

    @property
    def observation(self) -> torch.Tensor:
        """The latest measurement (or, with an estimator, estimate), ``(*batch_size, n)``: what the last step or reset
        returned as ``"observation"``, and what the next period's command is computed from."""
        return self._obs

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, u = tensordict["observation"], tensordict["action"]
        expected = (*self.batch_size, self.plant.action_dim)
        if u.shape != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(u.shape)}")
        x_next, measured, cost, failed = self._advance(obs, u)
        return self._transition(
            tensordict, observation=measured, cost=cost, true_next=x_next, failed=failed,
            true_state=x_next.detach().clone(),
        )  # fmt: skip

    @torch.no_grad()
    def advance(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One control period under the command ``u (*B, m)``, computed from the latest measurement (the
        ``"observation"`` the last step or reset returned), without TorchRL's bookkeeping: no step count,
        truncation, done flags or TensorDicts. Returns the true next state and its measurement, each
        ``(*B, n)``. For long frozen rollouts (:func:`~torchrl_kdhp.training.evaluate.frozen_steps`); a
        learner steps the env through :meth:`step`."""
        expected = (*self.batch_size, self.plant.action_dim)
        if u.shape != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(u.shape)}")
        x_next, measured, _, _ = self._advance(self.observation, u)
        return x_next, measured

    def replica(self, batch_size: Sequence[int], *, max_steps: int | None = None) -> RealPendulumEnv:
        """A fresh rig of the same plants, imperfections, estimator (its gain too) and limits with ``batch_size``
        elements (unseeded: call :meth:`seed_elements`), sharing this rig's compiled step (:meth:`_dynamics`
        reads only those constants, so it computes the same for any rig they define; a new batch size compiles
        once more)."""
        rig = RealPendulumEnv(
            self.plant, imperfections=self.imperfections, batch_size=batch_size, action_bound=self.action_bound,
            theta_limit=self.theta_limit, x_limit=self.x_limit, max_steps=self.max_steps if max_steps is None else max_steps,
            dtype=self.dtype, device=self.device,
        )  # fmt: skip
        rig.estimator, rig._gain = self.estimator, self._gain  # the same estimator, without solving for its gain again
        rig._compiled_dynamics = self._compiled_dynamics
        return rig


def _load_presets() -> dict[str, Imperfections]:
    """The emulated rigs of ``make_env("<plant>_real")``: each one's ``real`` block of its config
    ``conf/env/<plant>_real.yaml``, the one place their values (and the reasons for them) are
    written; docs/real_plant.md gives the LQR numbers."""
    directory = files("torchrl_kdhp.conf").joinpath("env")
    presets = {}
    for entry in sorted(directory.iterdir(), key=lambda e: e.name):
        if entry.name.endswith("_real.yaml"):
            block = OmegaConf.to_container(OmegaConf.create(entry.read_text()).real)
            presets[entry.name.removesuffix(".yaml")] = Imperfections.from_dict(block)
    return presets


PRESETS: dict[str, Imperfections] = _load_presets()
