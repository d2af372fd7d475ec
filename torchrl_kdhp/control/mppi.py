"""MPPI on the nominal model: TorchRL's :class:`~torchrl.modules.planners.MPPIPlanner` as a fixed controller.

The model-based alternative a user with the plant's model would pick before learning anything: at every
control step, sample action sequences, roll each one out on the model, and average the best ones (Williams,
Aldrich & Theodorou, "Model predictive path integral control using covariance variable importance
sampling", 2015). Nothing here learns; the planner reads the same nominal model the adaptive critics take
their Jacobians from, and on an emulated rig it plans from the measured state.
"""
from __future__ import annotations

import time

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data.tensor_specs import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.modules.planners import MPPIPlanner

from torchrl_kdhp.control.lqr import LQRPolicy
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import POSITIVE, check, integer, one_of, positive, positive_int

TERMINAL_VALUES = ("lqr", "none")


class ModelTransition(nn.Module):
    """One step of the model: ``(x, u) -> (x', -c(x, u))`` with ``u`` clipped to the bound, for any batch shape."""

    def __init__(self, plant: PlantModel, action_bound: float) -> None:
        super().__init__()
        self.plant = plant
        self.action_bound = positive("action_bound", action_bound)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = u.clamp(-self.action_bound, self.action_bound)
        return self.plant.step(x, u), -self.plant.cost(x, u).unsqueeze(-1)


class ModelPlanningEnv(ModelBasedEnvBase):
    """The nominal model as a stateless TorchRL env the planners roll out (any batch shape, never done).

    ``observation`` is the state, ``action`` the (clipped) acceleration, ``reward = -c(x, u)``. The imagined
    rollouts have no failure limits: leaving them ends a trial of the real env, and under the quadratic cost
    it is the costly direction already, where a termination would zero the rest of the rollout's cost and
    make failing look cheap.
    """

    def __init__(self, plant: PlantModel, action_bound: float) -> None:
        world_model = TensorDictModule(
            ModelTransition(plant, action_bound), in_keys=["observation", "action"], out_keys=["observation", "reward"]
        )
        super().__init__(world_model, device=plant.Q.device, batch_size=torch.Size([]))
        n, m, dtype = plant.state_dim, plant.action_dim, plant.Q.dtype
        self.observation_spec = Composite(observation=Unbounded((n,), dtype=dtype))
        self.action_spec = Bounded(-action_bound, action_bound, (m,), dtype=dtype)
        self.reward_spec = Unbounded((1,), dtype=dtype)

    def _reset(self, tensordict: TensorDictBase, **kwargs) -> TensorDictBase:
        return tensordict  # a planner always starts from the states it is given


class HorizonReturn(nn.Module):
    """The planner's score of each sampled action sequence: its discounted return over the horizon plus the
    discounted terminal value ``-gamma^H x_H^T P x_H`` (``P``: the discounted LQR Riccati solution; ``None``:
    no terminal value), minus the best candidate's, so that the planner's ``exp(temperature * score)``
    weights cannot overflow (a shift common to one state's candidates leaves their weights unchanged).

    Reads ``("next", "reward")`` and ``("next", "observation")`` of the rollouts ``(*B, K, H, ·)``; writes
    ``"advantage"`` ``(*B, K, H, 1)`` (every step of a candidate carries its score: the planner reads the first).
    """

    def __init__(self, gamma: float, P: torch.Tensor | None) -> None:
        super().__init__()
        self.gamma = float(gamma)
        self.register_buffer("P", P)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward = tensordict.get(("next", "reward"))  # (*B, K, H, 1)
        H = reward.shape[-2]
        discount = self.gamma ** torch.arange(H, dtype=reward.dtype, device=reward.device)
        score = (reward.squeeze(-1) * discount).sum(-1)  # (*B, K)
        if self.P is not None:
            x_H = tensordict.get(("next", "observation"))[..., -1, :]
            score = score - self.gamma**H * ((x_H @ self.P.to(x_H.dtype)) * x_H).sum(-1)
        score = score - score.amax(-1, keepdim=True)
        tensordict.set("advantage", score[..., None, None].expand(reward.shape).clone())
        return tensordict


class MPPIController(nn.Module):
    """``u = MPPI(x)`` for ``x (*batch, n)``: TorchRL's :class:`~torchrl.modules.planners.MPPIPlanner` on the
    nominal model (:class:`ModelPlanningEnv`), scored by :class:`HorizonReturn`.

    Every call plans afresh for every state of the batch: ``optim_steps`` rounds of ``candidates`` action
    sequences of ``horizon`` steps (the first round from mean 0 and std 1 m/s^2, the planner's), each round
    refitting the mean and std to the ``top_k`` best, weighted ``exp(temperature * score)``; the first
    action of the final mean is applied. The planner draws its noise from torch's global generator; the
    controller runs it on a stream of its own (seeded ``seed``, restored around each call), so its actions
    do not depend on other users of that generator. One stream serves the whole batch: a state's action
    depends on the states planned with it.

    Attributes:
        calls, seconds: planning calls made and their wall time (a call plans for the whole batch).
    """

    def __init__(
        self,
        plant: PlantModel,
        *,
        action_bound: float,
        gamma: float,
        horizon: int = 5,
        candidates: int = 64,
        top_k: int = 16,
        optim_steps: int = 3,
        temperature: float = 1000.0,
        terminal_value: str = "lqr",
        R: float = 1e-6,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        horizon, candidates = positive_int("horizon", horizon), positive_int("candidates", candidates)
        top_k, optim_steps = positive_int("top_k", top_k), positive_int("optim_steps", optim_steps)
        if top_k > candidates:
            raise ValueError(f"top_k must be at most candidates ({candidates}), got {top_k}")
        check("temperature", temperature, POSITIVE)
        check("terminal_value", terminal_value, one_of(TERMINAL_VALUES))
        check("seed", seed, integer(0))
        P = None
        if terminal_value == "lqr":
            P = LQRPolicy(plant, R=R, action_bound=None, gamma=gamma).P
        self.env = ModelPlanningEnv(plant, action_bound)
        self.planner = MPPIPlanner(
            self.env, HorizonReturn(gamma, P), temperature=float(temperature), planning_horizon=horizon,
            optim_steps=optim_steps, num_candidates=candidates, top_k=top_k,
        )  # fmt: skip
        self.state_dim = plant.state_dim
        self._rng = torch.Generator().manual_seed(int(seed)).get_state()
        self.calls, self.seconds = 0, 0.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1:] != (self.state_dim,):
            raise ValueError(f"x must have shape (*batch, {self.state_dim}), got {tuple(x.shape)}")
        start = time.perf_counter()
        td = TensorDict(observation=x, batch_size=x.shape[:-1], device=x.device)
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._rng)
            u = self.planner(td).get("action")
            self._rng = torch.get_rng_state()
        self.calls += 1
        self.seconds += time.perf_counter() - start
        return u


class MPPIPolicy(TensorDictModule):
    """:class:`MPPIController` as a TorchRL policy (``"observation"`` in, ``"action"`` out), for
    ``env.rollout`` and collectors; its keyword arguments are the controller's.

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> from torchrl_kdhp.control import MPPIPolicy
        >>> env = make_env("cartpole", batch_size=[2], seed=0)
        >>> policy = MPPIPolicy(env.plant, action_bound=env.action_bound, gamma=0.95, horizon=5, candidates=16, top_k=4)
        >>> bool(env.rollout(20, policy)["next", "done"].any())
        False
    """

    def __init__(self, plant: PlantModel, *, in_key: str = "observation", out_key: str = "action", **kwargs) -> None:
        super().__init__(MPPIController(plant, **kwargs), in_keys=[in_key], out_keys=[out_key])
