"""HDPLoss and KHDPLoss: Heuristic Dynamic Programming, a value critic V(x) (an MLP; a kernel critic learned in
closed form) and an actor trained through the model with the critic's dV/dx."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_kdhp.objectives.common import DualHeuristicLoss, value_gradient
from torchrl_kdhp.objectives.kdhp import KDHPLoss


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
        """``dV/dx`` at ``x (*S, *B, n)`` by autograd (:func:`value_gradient`)."""
        return value_gradient(self.critic_network, x)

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


class KHDPLoss(KDHPLoss):
    """Kernel HDP (Xu, Hou, Lian & He, "Online learning control using adaptive critic designs with sparse kernel
    machines", IEEE TNNLS 2013): KDHP's kernel critic in its scalar value mode, ``V(x) = sum_i alpha_i k(x, x_i)``
    (``KernelCritic(out_dim=1)``), and HDP's actor.

    :meth:`update_critic` is KDHP's (the ALD test, then one kernel RLS-TD step, traces and forgetting as the
    critic has them) towards ``c(x_t, u_t) + gamma V(x_{t+1})``, the applied action's cost; the actor's gradient
    is eq. (19) with ``lambda(x_{t+1}) = dV/dx (x_{t+1})`` by autograd through the kernel. No fused step (the
    learner runs the two calls; ``compile=true`` compiles the model's derivatives and the env's dynamics).

    Args and keyword args: :class:`KDHPLoss`'s, with ``critic_network`` a ``KernelCritic`` of ``out_dim = 1``.
    """

    fused_step = None

    def __init__(self, actor_network, critic_network, plant, **kwargs) -> None:
        super().__init__(actor_network, critic_network, plant, **kwargs)
        if critic_network.out_dim != 1:
            raise ValueError(f"KHDPLoss needs a value critic, KernelCritic(out_dim=1), got out_dim={critic_network.out_dim}")

    def td_terms(self, tensordict: TensorDictBase, terms) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The RLS-TD step's ``(grad_cost, D)``: the applied action's cost ``c(x_t, u_t)`` ``(*S, *B, 1)`` and the
        identity (``V(x_t) ~ c + gamma V(x_{t+1})``)."""
        k = self.tensor_keys
        return self.plant.cost(self.read(tensordict, k.observation), self.read(tensordict, k.action)).unsqueeze(-1), None

    def costate(self, x: torch.Tensor) -> torch.Tensor:
        """``dV/dx`` at ``x (*S, *B, n)`` by autograd through the kernel (:func:`value_gradient`)."""
        return value_gradient(self.critic_network, x)
