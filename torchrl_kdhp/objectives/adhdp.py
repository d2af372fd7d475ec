"""ADHDPLoss: action-dependent HDP, a Q(x, u) critic and an actor trained through it, with no plant model."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_kdhp.objectives.common import DualHeuristicLoss, value_gradient


class ADHDPLoss(DualHeuristicLoss):
    """ADHDP (Prokhorov & Wunsch, "Adaptive critic designs", IEEE TNN 1997): the critic learns the action value
    ``Q(x, u) ~ c(x, u) + gamma V(x')`` from observed costs; the actor descends ``dQ/du``. No model enters: the
    cost is read from the tensordict (``c = -("next", "reward")``), ``x_{t+1}`` from the transition, and the
    plant given is used for its sizes only.

    The critic's loss is ``0.5 (target - Q(x_t, u_t))^2`` with the fixed target ``c_t + gamma Q(x_{t+1},
    u(x_{t+1}))`` (the actor's action at the next state: SARSA's on-policy target without the next step's
    exploration; semi-gradient); ``loss_actor``'s gradient is ``dQ/du (x_t, u(x_t)) du/dtheta`` (the critic's
    derivative held fixed, so the actor's loss moves no critic weight). Both are summed over the learning runs.
    Learning ``Q``'s dependence on ``u`` needs actions that vary apart from the state: the applied action should
    carry exploration noise (``algo=adhdp``'s ``exploration_std``).

    Args:
        actor_network (MLPActor or TensorDictModule wrapping one): the policy, batched over runs.
        critic_network (nn.Module): ``Q(z)`` of ``z = [x, u]``, ``(*S, *B, n + m) -> (*S, *B, 1)``, e.g.
            ``MLPCritic(in_dim=n + m, out_dim=1)``, differentiable in ``z``.
        plant (PlantModel): the plant's sizes (its model is not used).

    Keyword Args:
        gamma (float): discount. Default 0.95. Also :class:`DualHeuristicLoss`'s ``runs_first`` and
            ``bootstrap_terminal``; the tensordict needs ``("next", "reward")`` besides its keys.

    Examples:
        >>> from torchrl_kdhp import MLPActor, MLPCritic, make_env
        >>> from torchrl_kdhp.actors import make_actor_policy
        >>> from torchrl_kdhp.objectives import ADHDPLoss
        >>> env = make_env("cartpole", batch_size=[2], seed=0)
        >>> actor, critic = MLPActor(in_dim=4, batch_shape=(2,)), MLPCritic(in_dim=5, out_dim=1, batch_shape=(2,))
        >>> out = ADHDPLoss(actor, critic, env.plant)(env.rand_step(make_actor_policy(actor)(env.reset())))
        >>> (out["loss_actor"] + out["loss_critic"]).backward()
        >>> ("next", "reward") in ADHDPLoss(actor, critic, env.plant).in_keys
        True
    """

    out_keys = ["loss_actor", "loss_critic", "td_residual", "dJ_du"]

    def __init__(self, actor_network, critic_network, plant, **kwargs) -> None:
        super().__init__(actor_network, critic_network, plant, **kwargs)
        in_dim = getattr(critic_network, "in_dim", None)
        if in_dim is not None and in_dim != plant.state_dim + plant.action_dim:
            raise ValueError(f"ADHDPLoss needs a critic of [x, u], in_dim={plant.state_dim + plant.action_dim}, got in_dim={in_dim}")

    @property
    def in_keys(self) -> list:
        """:class:`DualHeuristicLoss`'s keys and ``("next", "reward")``, the observed cost's negative."""
        return sorted({*super().in_keys, ("next", "reward")}, key=str)

    def q(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``Q(x, u)`` ``(*S, *B)``."""
        return self.critic_network(torch.cat((x, u), -1)).squeeze(-1)

    def action_gradient(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``dQ/du`` at ``(x, u)`` ``(*S, *B, m)``, detached (:func:`value_gradient` of ``Q(x, .)``)."""
        return value_gradient(lambda a: self.q(x.detach(), a), u)

    def costate(self, x: torch.Tensor) -> torch.Tensor:
        """``dV/dx`` of ``V(x) = Q(x, u(x))`` (through the actor too) at ``x (*S, *B, n)``, detached."""
        return value_gradient(lambda s: self.q(s, self.actor_network(s)), x)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        k = self.tensor_keys
        x, u = self.read(td, k.observation).detach(), self.read(td, k.action).detach()
        x_next = self.read(td, ("next", k.observation)).detach()
        cost = -self.read(td, ("next", "reward")).detach().reshape(td.batch_size)
        terminal = self.terminal(td)
        with torch.no_grad():
            q_next = self.q(x_next, self.actor_network(x_next))
            if terminal is not None:  # no cost-to-go past a terminal state
                q_next = torch.where(terminal, 0.0, q_next)
            target = cost + self.gamma * q_next
        residual = target - self.q(x, u)
        loss_critic = self.masked_run_sum(0.5 * residual.pow(2), mask)
        u_pi = self.actor_network(x)
        dJdu = self.action_gradient(x, u_pi)
        loss_actor = self.masked_run_sum((u_pi * dJdu).sum(-1), mask)
        return TensorDict({
            "loss_actor": loss_actor,
            "loss_critic": loss_critic,
            "td_residual": self.masked_mean(residual.detach().abs(), mask),
            "dJ_du": self.masked_mean(dJdu.norm(dim=-1), mask),
        }, batch_size=[])  # fmt: skip
