"""TorchRL's DDPG, TD3 and SAC, built from an ``algo`` config for a balancing env: networks, loss, optimizers.

Nothing of the algorithms is re-implemented here: the losses are TorchRL's :class:`~torchrl.objectives.DDPGLoss`,
:class:`~torchrl.objectives.TD3Loss` and :class:`~torchrl.objectives.SACLoss`, the target networks follow
:class:`~torchrl.objectives.SoftUpdate`, exploration is TorchRL's
:class:`~torchrl.modules.AdditiveGaussianModule` (DDPG, TD3) or the policy's own ``TanhNormal`` (SAC).
This module only wires them (:func:`build_ddpg`, :func:`build_td3`, :func:`build_sac`), and :meth:`Baseline.update` does one gradient step in the order TorchRL's
reference scripts (``sota-implementations/{ddpg,td3,sac}``) use.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP, AdditiveGaussianModule, ProbabilisticActor, TanhModule, TanhNormal, ValueOperator
from torchrl.objectives import DDPGLoss, LossModule, SACLoss, SoftUpdate, TD3Loss, ValueEstimators


class InputScale(nn.Module):
    """``x / scale`` in the network's float32: a fixed divisor in front of a network, ``(*batch, n)`` -> ``(*batch, n)``.

    The env's float64 observation is cast here, not by an env transform, because the env steps the plant
    from the observation it is given. Only the observation is scaled when the network also takes the action.
    """

    def __init__(self, scale: Sequence[float] | None, n: int) -> None:
        super().__init__()
        self.register_buffer("inv", torch.ones(n) if scale is None else 1.0 / torch.tensor(list(scale)))

    def forward(self, observation: torch.Tensor, *rest: torch.Tensor) -> torch.Tensor:
        return torch.cat([observation.to(self.inv.dtype) * self.inv, *rest], -1)


class _Scaled(nn.Module):
    """``body(scale(*inputs))``: a TorchRL :class:`~torchrl.modules.MLP` behind the fixed input scale."""

    def __init__(self, scale: InputScale, in_features: int, out_features: int, a: DictConfig) -> None:
        super().__init__()
        self.scale = scale
        self.body = MLP(in_features=in_features, out_features=out_features, num_cells=[a.hidden] * a.layers,
                        activation_class=nn.ReLU)  # fmt: skip

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.body(self.scale(*inputs))


@dataclass
class Baseline:
    """One TorchRL agent: the exploring policy for the collector, the deterministic actor, its loss and updates.

    ``update(batch, step)`` does one gradient step on a replay sample and returns the loss's metrics;
    ``step`` is the update's index (TD3 updates its actor and targets every ``policy_delay`` steps).
    ``critic_loss`` names the loss's critic entry (``loss_value`` for DDPG, ``loss_qvalue`` for TD3 and SAC).
    """

    loss: LossModule
    actor: TensorDictModule
    explore: TensorDictModule
    actor_optim: torch.optim.Optimizer
    critic_optim: torch.optim.Optimizer
    alpha_optim: torch.optim.Optimizer | None
    target_updater: SoftUpdate
    critic_loss: str = "loss_qvalue"
    policy_delay: int = 1

    def update(self, batch: TensorDictBase, step: int) -> dict[str, float]:
        out = self.loss(batch)
        update_actor = step % self.policy_delay == 0
        self.critic_optim.zero_grad()
        self.actor_optim.zero_grad()
        if self.alpha_optim is not None:
            self.alpha_optim.zero_grad()
        total = out[self.critic_loss]
        if update_actor:
            total = total + out["loss_actor"]
            if self.alpha_optim is not None:
                total = total + out["loss_alpha"]
        total.backward()  # the losses detach each other's targets: one backward serves all three
        self.critic_optim.step()
        if update_actor:
            self.actor_optim.step()
            if self.alpha_optim is not None:
                self.alpha_optim.step()
            self.target_updater.step()
        return {k: float(v.detach()) for k, v in out.items() if v.numel() == 1}


def _qvalue(a: DictConfig, scale: Sequence[float] | None, n: int, m: int) -> ValueOperator:
    return ValueOperator(_Scaled(InputScale(scale, n), n + m, 1, a), in_keys=["observation", "action"])


def _deterministic_actor(a: DictConfig, scale: Sequence[float] | None, n: int, action_spec: TensorSpec):
    """A tanh-squashed deterministic actor (DDPG, TD3) and the same with TorchRL's Gaussian exploration noise."""
    m = action_spec.shape[-1]
    net = TensorDictModule(_Scaled(InputScale(scale, n), n, m, a), in_keys=["observation"], out_keys=["param"])
    actor = TensorDictSequential(net, TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec))
    noise = AdditiveGaussianModule(action_spec, sigma_init=a.exploration_noise, sigma_end=a.exploration_noise,
                                   annealing_num_steps=1)  # fmt: skip
    return actor, TensorDictSequential(actor, noise)


def _assemble(a: DictConfig, loss: LossModule, actor, explore, critic_params, **kwargs) -> Baseline:
    """The optimizers (Adam), the target updater (``SoftUpdate``) and TD(0) targets around a TorchRL loss."""
    loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
    actor_params = list(loss.actor_network_params.flatten_keys().values())
    return Baseline(
        loss=loss, actor=actor, explore=explore,
        actor_optim=torch.optim.Adam(actor_params, lr=a.lr_actor),
        critic_optim=torch.optim.Adam(list(critic_params().flatten_keys().values()), lr=a.lr_critic),
        target_updater=SoftUpdate(loss, tau=a.tau), **kwargs,
    )  # fmt: skip


def _scale(cfg: DictConfig) -> list[float] | None:
    return list(cfg.env.actor_scale) if cfg.algo.scale_inputs else None


def build_ddpg(cfg: DictConfig, action_spec: TensorSpec, state_dim: int) -> Baseline:
    """TorchRL's DDPG for ``cfg.algo``: a deterministic tanh actor, one Q-network, target actor and critic.

    ``action_spec`` is the (float32, bounded) action spec of the training env; actions are squashed into
    its bounds by ``tanh``. With ``algo.scale_inputs`` the networks divide the state by ``env.actor_scale``.
    """
    a, n = cfg.algo, state_dim
    qvalue = _qvalue(a, _scale(cfg), n, action_spec.shape[-1])  # first: the networks draw their weights in this order
    actor, explore = _deterministic_actor(a, _scale(cfg), n, action_spec)
    loss = DDPGLoss(actor, qvalue, loss_function="l2",
                    delay_actor=True, delay_value=True)  # fmt: skip
    return _assemble(a, loss, actor, explore, lambda: loss.value_network_params, alpha_optim=None, critic_loss="loss_value")


def build_td3(cfg: DictConfig, action_spec: TensorSpec, state_dim: int) -> Baseline:
    """TorchRL's TD3 for ``cfg.algo``: two Q-networks, target policy smoothing, a delayed actor (see :func:`build_ddpg`)."""
    a, n = cfg.algo, state_dim
    qvalue = _qvalue(a, _scale(cfg), n, action_spec.shape[-1])
    actor, explore = _deterministic_actor(a, _scale(cfg), n, action_spec)
    loss = TD3Loss(actor, qvalue, action_spec=action_spec,
                   num_qvalue_nets=2, loss_function="l2", policy_noise=a.policy_noise, noise_clip=a.noise_clip)  # fmt: skip
    return _assemble(a, loss, actor, explore, lambda: loss.qvalue_network_params, alpha_optim=None,
                     policy_delay=a.policy_delay)  # fmt: skip


def build_sac(cfg: DictConfig, action_spec: TensorSpec, state_dim: int) -> Baseline:
    """TorchRL's SAC for ``cfg.algo``: a TanhNormal actor, two Q-networks, a learned entropy weight (see :func:`build_ddpg`)."""
    a, n, m = cfg.algo, state_dim, action_spec.shape[-1]
    qvalue = _qvalue(a, _scale(cfg), n, m)
    body = TensorDictModule(nn.Sequential(_Scaled(InputScale(_scale(cfg), n), n, 2 * m, a), NormalParamExtractor()),
                            in_keys=["observation"], out_keys=["loc", "scale"])  # fmt: skip
    actor = ProbabilisticActor(
        body, in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
    )  # fmt: skip
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, alpha_init=a.alpha_init,
                   action_spec=action_spec, loss_function="l2")  # fmt: skip
    return _assemble(a, loss, actor, actor, lambda: loss.qvalue_network_params,
                     alpha_optim=torch.optim.Adam([loss.log_alpha], lr=a.lr_alpha))  # fmt: skip
