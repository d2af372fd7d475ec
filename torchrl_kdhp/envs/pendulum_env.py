"""PendulumEnv: a TorchRL environment around any :class:`~torchrl_kdhp.plants.PlantModel`, batched over runs."""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_kdhp._compile import call_compiled, compile_step
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import positive, positive_int


class PendulumEnv(EnvBase):
    """The paper's balancing task on a plant: ``reward = -cost``, failure limits, per-element resets.

    Each of the ``batch_size`` elements is an independent run: it has its own random stream (element
    ``i`` of an env seeded ``s`` draws exactly what element 0 of a one-element env seeded ``s + i``
    draws), resets on its own to the plant's initial distribution (uniform in ``[init_low, init_high]``,
    the paper's Sec. IV-A ranges) and fails on its own. The action is clipped to ``[-action_bound,
    action_bound]`` (the actuator's saturation) before the plant sees it; gradients flow through
    :meth:`step`, so model-based learners may differentiate a transition.

    Keys: ``"observation"`` (the full state, ``(*B, n)``), ``"action"`` (``(*B, m)``),
    ``("next", "reward")`` ``= -c(x_t, u_t)`` (``(*B, 1)``), ``"terminated"`` when a pole leaves
    ``|theta| <= theta_limit`` or the cart leaves ``|x| <= x_limit``, ``"truncated"`` after
    ``max_steps`` steps, and ``"step_count"`` (steps since the element's last reset).

    Args:
        plant (PlantModel): the dynamics; moved to ``dtype`` and ``device``.

    Keyword Args:
        batch_size (sequence of int): the runs, e.g. ``[R]``. Default ``()``.
        action_bound (float): ``|u| <= action_bound`` in m/s^2. Default 10.0.
        theta_limit (float): failure angle for every pole, rad. Default 12 deg.
        x_limit (float): failure cart position, m. Default 0.5.
        max_steps (int): truncation (and success) length of a trial. Default 10,000.
        seed (int | None): seeds element ``i`` with ``seed + i``.
        dtype (torch.dtype): Default ``torch.float64``.
        device: Default CPU.

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> env = make_env("cartpole", batch_size=[8], seed=0)
        >>> td = env.rollout(5)
        >>> td["next", "reward"].shape
        torch.Size([8, 5, 1])
    """

    batch_locked = True
    _supports_set_state = True

    def __init__(
        self,
        plant: PlantModel,
        *,
        batch_size: Sequence[int] = (),
        action_bound: float = 10.0,
        theta_limit: float = math.radians(12.0),
        x_limit: float = 0.5,
        max_steps: int = 10_000,
        seed: int | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(plant, PlantModel):
            raise TypeError(f"plant must be a PlantModel, got {type(plant).__name__}")
        self.action_bound = positive("action_bound", action_bound)
        self.theta_limit = positive("theta_limit", theta_limit)
        self.x_limit = positive("x_limit", x_limit)
        self.max_steps = positive_int("max_steps", max_steps)
        device = torch.device("cpu") if device is None else torch.device(device)
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.plant = plant.to(dtype=dtype, device=device)
        self.dtype = dtype
        self._make_specs()
        B, n = self.batch_size, plant.state_dim
        self._state = torch.zeros(*B, n, dtype=dtype, device=device)
        self._step_count = torch.zeros(*B, 1, dtype=torch.int64, device=device)
        self._generators = [torch.Generator(device=device) for _ in range(max(self.batch_size.numel(), 1))]
        self._compiled_dynamics = None
        if seed is not None:
            self.set_seed(seed)

    def _make_specs(self) -> None:
        B, n, m, dev, dt = self.batch_size, self.plant.state_dim, self.plant.action_dim, self.device, self.dtype
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*B, n), dtype=dt, device=dev),
            step_count=Unbounded(shape=(*B, 1), dtype=torch.int64, device=dev),
            shape=B,
            device=dev,
        )
        self.action_spec = Bounded(-self.action_bound, self.action_bound, shape=(*B, m), dtype=dt, device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=dt, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            shape=B,
            device=dev,
        )

    def _set_seed(self, seed: int | None) -> None:
        seed = 0 if seed is None else int(seed)
        self.seed_elements([seed + i for i in range(len(self._generators))])

    def seed_elements(self, seeds: Sequence[int]) -> None:
        """Seed each batch element's generator on its own (e.g. the runs ``[3, 7, 9]`` of an experiment)."""
        if len(seeds) != len(self._generators):
            raise ValueError(f"seeds must have one entry per batch element ({len(self._generators)}), got {len(seeds)}")
        for g, s in zip(self._generators, seeds):
            g.manual_seed(int(s))

    def failed(self, x: torch.Tensor) -> torch.Tensor:
        """``True`` where a pole or the cart is beyond its limit, or the state is not finite (a diverged
        state compares False against any limit): ``x (*batch, n)`` -> ``(*batch,)``."""
        angles = x[..., list(self.plant.angle_indices)]
        beyond = (angles.abs() > self.theta_limit).any(-1) | (x[..., self.plant.position_index].abs() > self.x_limit)
        return beyond | ~torch.isfinite(x).all(-1)

    def _draw_initial_states(self, mask: torch.Tensor) -> torch.Tensor:
        """Fresh states for the masked elements, each from its own generator (a loop over resets only)."""
        state = self._state.clone()
        flat = state.view(-1, self.plant.state_dim)
        for i in mask.reshape(-1).nonzero().flatten().tolist():
            flat[i] = self.plant.sample_initial_state((), generator=self._generators[i])
        return state

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        B = self.batch_size
        mask = torch.ones(B, dtype=torch.bool, device=self.device)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(B)
        if kwargs.get("set_state") and tensordict is not None and "observation" in tensordict.keys():
            given = tensordict["observation"].to(self.dtype)
            if given.shape != self._state.shape:
                raise ValueError(f"observation must have shape {tuple(self._state.shape)}, got {tuple(given.shape)}")
            state = torch.where(mask.unsqueeze(-1), given, self._state)
        else:
            state = self._draw_initial_states(mask)
        self._state = state
        self._step_count = torch.where(mask.unsqueeze(-1), 0, self._step_count)
        false = torch.zeros(*B, 1, dtype=torch.bool, device=self.device)
        return TensorDict(
            observation=state.clone(),
            step_count=self._step_count.clone(),
            done=false,
            terminated=false.clone(),
            truncated=false.clone(),
            batch_size=B,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        x, u = tensordict["observation"], tensordict["action"]
        expected = (*self.batch_size, self.plant.action_dim)
        if u.shape != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(u.shape)}")
        x_next, _, cost, failed = self._advance(x, u)
        return self._transition(tensordict, observation=x_next, cost=cost, true_next=x_next, failed=failed)

    def _advance(self, obs: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Run :meth:`_dynamics` from the observation ``obs`` (here the state itself; compiled after
        :meth:`compile_dynamics`, unless a gradient is asked for) and keep the next state. Returns ``(x_next,
        observation, cost, failed)``, the next true state and what the next observation is (here the same)."""
        if self._compiled_dynamics is not None and not (torch.is_grad_enabled() and (obs.requires_grad or u.requires_grad)):
            x_next, cost, failed = call_compiled(self, "_compiled_dynamics", self._dynamics, obs, u)
        else:  # differentiable: a model-based learner may differentiate the transition
            x_next, cost, failed = self._dynamics(obs, u)
        self._state = x_next.detach()
        return x_next, x_next, cost, failed

    @property
    def observation(self) -> torch.Tensor:
        """The latest observation, ``(*batch_size, n)``: what the last step or reset returned as ``"observation"``
        (here the plant's state; on an emulated rig its measurement)."""
        return self._state

    @torch.no_grad()
    def step_tensors(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step under the action ``u (*B, m)`` from the latest observation, as :meth:`step` takes it but on
        plain tensors, for a loop that holds no TensorDict (:func:`~torchrl_kdhp.training.run_protocol`'s):
        the same dynamics (compiled after :meth:`compile_dynamics`), step count and done flags, without TorchRL's
        bookkeeping and without gradients. Returns ``(observation, cost, terminated, truncated)``, ``(*B, n)``,
        ``(*B,)`` and bool ``(*B,)`` twice; an element that is done is not reset here (:meth:`reset_tensors`)."""
        expected = (*self.batch_size, self.plant.action_dim)
        if u.shape != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(u.shape)}")
        x_next, observation, cost, failed = self._advance(self.observation, u)
        terminated, truncated = self._count_step(self._step_count, x_next, failed)
        return observation, cost, terminated.squeeze(-1), truncated.squeeze(-1)

    def reset_tensors(self, mask: torch.Tensor) -> torch.Tensor:
        """Reset the elements ``mask`` (bool ``(*B,)``) as :meth:`reset` with ``"_reset"`` does (the same draws);
        returns the observation of every element, ``(*B, n)``."""
        reset = TensorDict(_reset=mask.reshape(*self.batch_size, 1), batch_size=self.batch_size, device=self.device)
        return self._reset(reset)["observation"]

    def _dynamics(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x_{t+1}``, ``c(x_t, u_t)`` and the failure of ``x_{t+1}``, with ``u`` clipped to the bound."""
        u = u.clamp(-self.action_bound, self.action_bound)
        x_next = self.plant.step(x, u)
        return x_next, self.plant.cost(x, u), self.failed(x_next)

    def compile_dynamics(self) -> PendulumEnv:
        """Run the plant step, cost and failure test of :meth:`_step` as one ``torch.compile``d function when
        no gradient is asked for (TorchRL's step bookkeeping stays eager). Seconds to compile, then about
        0.5 ms less per step on the 2-core CPU (docs/benchmarks.md); falls back to eager with a warning if
        compilation fails. An emulated rig compiles its whole control period (its own ``_dynamics``).
        Returns ``self``."""
        self._compiled_dynamics = compile_step(self._dynamics)
        return self

    def _transition(
        self, tensordict: TensorDictBase, *, observation: torch.Tensor, cost: torch.Tensor, true_next: torch.Tensor,
        failed: torch.Tensor | None = None, **extra,
    ) -> TensorDictBase:
        """The step's output: counts the step, judges failure on ``true_next`` (unless given as ``failed``)
        and truncation on the count."""
        terminated, truncated = self._count_step(tensordict.get("step_count", self._step_count), true_next, failed)
        return TensorDict(
            observation=observation,
            step_count=self._step_count.clone(),
            reward=-cost.unsqueeze(-1),
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
            **extra,
            batch_size=self.batch_size,
            device=self.device,
        )

    def _count_step(self, count: torch.Tensor, true_next: torch.Tensor, failed: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Count a step after the elements' ``count`` (``(*B, 1)``); judge failure on ``true_next`` (unless given as
        ``failed``) and truncation on the count. Returns ``terminated`` and ``truncated``, bool ``(*B, 1)``."""
        self._step_count = count + 1
        terminated = (self.failed(true_next) if failed is None else failed).unsqueeze(-1)
        return terminated, (self._step_count >= self.max_steps) & ~terminated

    @property
    def state(self) -> torch.Tensor:
        """The plant's current state, ``(*batch_size, n)`` (on an emulated rig the true state, which the
        observation only measures). Read-only: :meth:`reset` with ``set_state=True`` sets it."""
        return self._state

    def rng_state(self) -> list[torch.Tensor]:
        """The per-element generator states, for checkpoints (see :meth:`set_rng_state`)."""
        return [g.get_state() for g in self._generators]

    def set_rng_state(self, states: Sequence[torch.Tensor]) -> None:
        """Restore generator states saved by :meth:`rng_state`."""
        if len(states) != len(self._generators):
            raise ValueError(f"expected {len(self._generators)} generator states, got {len(states)}")
        for g, s in zip(self._generators, states):
            g.set_state(s)
