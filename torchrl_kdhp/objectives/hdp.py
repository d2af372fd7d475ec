"""HDPLoss: Heuristic Dynamic Programming, a value critic V(x) and an actor trained through the model."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_kdhp.objectives.common import DualHeuristicLoss


class HDPLoss(DualHeuristicLoss):
    """HDP (Prokhorov & Wunsch, "Adaptive critic designs", IEEE TNN 1997): the critic learns the value
    ``V(x) ~ sum_t gamma^t c_t``; the actor learns through the model and ``dV/dx`` of the critic.

    The critic's loss is ``0.5 (target - V(x_t))^2`` with the fixed target ``c(x_t, u_t) + gamma V(x_{t+1})``
    (the applied action's cost; the target carries no gradient: semi-gradient TD(0)); ``loss_actor``'s
    gradient is DHP's eq. (19) with the critic's costate taken by autograd, ``lambda(x_{t+1}) =
    dV/dx (x_{t+1})``: ``(dc/du + gamma dV/dx(x_{t+1})^T G) du/dtheta``. Both are summed over the learning
    runs, as :class:`DHPLoss`'s are; the same keys, mask and layouts (:class:`DualHeuristicLoss`).

    Args:
        actor_network (MLPActor or TensorDictModule wrapping one): the policy, batched over runs.
        critic_network (nn.Module): ``V(x)``, ``(*S, *B, n) -> (*S, *B, 1)``, e.g. ``MLPCritic(out_dim=1)``,
            differentiable in ``x``.
        plant (PlantModel): the learner's model.

    Keyword Args:
        gamma (float): discount. Default 0.95.

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> from torchrl_kdhp.actors import MLPActor, make_actor_policy
        >>> from torchrl_kdhp.critics import MLPCritic
        >>> from torchrl_kdhp.objectives import HDPLoss
        >>> env = make_env("cartpole", batch_size=[3], seed=0)
        >>> actor, critic = MLPActor(in_dim=4, batch_shape=(3,)), MLPCritic(in_dim=4, out_dim=1, batch_shape=(3,))
        >>> loss = HDPLoss(actor, critic, env.plant)
        >>> out = loss(env.rand_step(make_actor_policy(actor)(env.reset())))
        >>> (out["loss_actor"] + out["loss_critic"]).backward()
    """

    out_keys = ["loss_actor", "loss_critic", "td_residual", "dJ_du"]

    def costate(self, x: torch.Tensor) -> torch.Tensor:
        """``dV/dx`` at ``x (*S, *B, n)`` by autograd, detached: every run's ``V`` depends on its own state only,
        so the gradient of the sum is each run's own."""
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            (grad,) = torch.autograd.grad(self.critic_network(x).sum(), x)
        return grad

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        k = self.tensor_keys
        x, u = self.read(td, k.observation).detach(), self.read(td, k.action).detach()
        x_next = self.read(td, ("next", k.observation)).detach()
        terminal = self.terminal(td)
        with torch.no_grad():
            v_next = self.critic_network(x_next).squeeze(-1)
            if terminal is not None:  # no cost-to-go past a terminal state
                v_next = torch.where(terminal, 0.0, v_next)
            target = self.plant.cost(x, u) + self.gamma * v_next
        residual = target - self.critic_network(x).squeeze(-1)
        per_run = 0.5 * residual.pow(2)
        loss_critic = self.run_sum(torch.where(mask, per_run, torch.zeros_like(per_run)))
        lam_next = self.no_cost_to_go(td, self.costate(x_next))
        loss_actor, dJdu = self.actor_loss(self.transition_terms(td, need_D=False), lam_next, mask)
        return TensorDict({
            "loss_actor": loss_actor,
            "loss_critic": loss_critic,
            "td_residual": self.masked_mean(residual.detach().abs(), mask),
            "dJ_du": self.masked_mean(dJdu.norm(dim=-1).detach(), mask),
        }, batch_size=[])  # fmt: skip
