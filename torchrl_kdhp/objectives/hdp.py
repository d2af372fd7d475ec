"""HDPLoss, GDHPLoss and KHDPLoss: Heuristic Dynamic Programming, a value critic V(x) (an MLP; a kernel critic
learned in closed form) and an actor trained through the model with the critic's dV/dx; GDHP trains the value
critic on DHP's costate error as well."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_kdhp.objectives.common import DualHeuristicLoss, value_gradient
from torchrl_kdhp.objectives.kdhp import KDHPLoss
from torchrl_kdhp.validation import check, number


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

    def value_critic_loss(self, td: TensorDictBase, v: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The residual ``target - V(x_t)`` of ``v = V(x_t) (*S, *B)`` with the fixed target ``c(x_t, u_t) + gamma
        V(x_{t+1})`` (the applied action's cost; 0 past a terminal state), and its half square summed over the
        learning runs (averaged over samples)."""
        k = self.tensor_keys
        x, u = self.read(td, k.observation).detach(), self.read(td, k.action).detach()
        terminal = self.terminal(td)
        with torch.no_grad():
            v_next = self.critic_network(self.read(td, ("next", k.observation)).detach()).squeeze(-1)
            if terminal is not None:  # no cost-to-go past a terminal state
                v_next = torch.where(terminal, 0.0, v_next)
            target = self.plant.cost(x, u) + self.gamma * v_next
        residual = target - v
        return residual, self.masked_run_sum(0.5 * residual.pow(2), mask)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        k = self.tensor_keys
        residual, loss_critic = self.value_critic_loss(td, self.critic_network(self.read(td, k.observation).detach()).squeeze(-1), mask)
        lam_next = self.no_cost_to_go(td, self.costate(self.read(td, ("next", k.observation)).detach()))
        loss_actor, dJdu = self.actor_loss(self.transition_terms(td, need_D=False), lam_next, mask)
        return TensorDict({
            "loss_actor": loss_actor,
            "loss_critic": loss_critic,
            "td_residual": self.masked_mean(residual.detach().abs(), mask),
            "dJ_du": self.masked_mean(dJdu.norm(dim=-1).detach(), mask),
        }, batch_size=[])  # fmt: skip


class GDHPLoss(HDPLoss):
    """GDHP, globalized dual heuristic programming (Prokhorov & Wunsch, "Adaptive critic designs", IEEE TNN 1997):
    HDP's value critic ``V(x)`` trained on both HDP's and DHP's errors, and HDP's actor.

    ``loss_critic = (1 - eta) * 0.5 (c + gamma V(x_{t+1}) - V(x_t))^2 + eta * 0.5 ||dc/dx_t + gamma D^T
    dV/dx(x_{t+1}) - dV/dx(x_t)||^2`` with both targets fixed (semi-gradient), ``eta = costate_weight``: the
    value's TD error and DHP's costate error (eq. 13, ``D`` of eq. 14) of the critic's own gradient, which
    autograd differentiates once more to reach the critic's parameters. ``eta = 0`` is HDP; ``eta = 1`` trains
    ``V`` on its gradient alone (``V`` then only up to a constant, which the actor never uses). The actor's
    gradient is :class:`HDPLoss`'s.

    Args and keyword args: :class:`HDPLoss`'s, and

    Keyword Args:
        costate_weight (float): ``eta`` in [0, 1]. Default 0.2 (algo=gdhp's, chosen on tuning seeds).

    Examples:
        >>> from torchrl_kdhp import MLPActor, MLPCritic, make_env
        >>> from torchrl_kdhp.actors import make_actor_policy
        >>> from torchrl_kdhp.objectives import GDHPLoss
        >>> env = make_env("cartpole", batch_size=[2], seed=0)
        >>> nets = MLPActor(in_dim=4, batch_shape=(2,)), MLPCritic(in_dim=4, out_dim=1, batch_shape=(2,))
        >>> out = GDHPLoss(*nets, env.plant)(env.rand_step(make_actor_policy(nets[0])(env.reset())))
        >>> out["loss_critic"].backward()  # through dV/dx: the costate error reaches the critic's weights
        >>> sorted(out.keys())[:3]
        ['costate_residual', 'dJ_du', 'loss_actor']
    """

    out_keys = ["loss_actor", "loss_critic", "td_residual", "costate_residual", "dJ_du"]

    def __init__(self, actor_network, critic_network, plant, *, costate_weight: float = 0.2, **kwargs) -> None:
        super().__init__(actor_network, critic_network, plant, **kwargs)
        self.costate_weight = float(check("costate_weight", costate_weight, number(0, 1)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        k = self.tensor_keys
        terms = self.transition_terms(td)  # D and the total dc/dx for the costate target, u for the actor
        with torch.enable_grad():
            x = self.read(td, k.observation).detach().requires_grad_(True)
            v = self.critic_network(x)
            (lam,) = torch.autograd.grad(v.sum(), x, create_graph=True)  # dV/dx(x_t), differentiable in the weights
        lam_next = self.no_cost_to_go(td, self.costate(self.read(td, ("next", k.observation)).detach()))
        value_residual, loss_value = self.value_critic_loss(td, v.squeeze(-1), mask)
        costate_residual, loss_costate = self.costate_critic_loss(terms, lam, lam_next, mask)
        eta = self.costate_weight
        loss_actor, dJdu = self.actor_loss(terms, lam_next, mask)
        return TensorDict({
            "loss_actor": loss_actor,
            "loss_critic": (1.0 - eta) * loss_value + eta * loss_costate,
            "td_residual": self.masked_mean(value_residual.detach().abs(), mask),
            "costate_residual": self.masked_mean(costate_residual.detach().norm(dim=-1), mask),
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

    Args and keyword args: :class:`KDHPLoss`'s, with ``critic_network`` a ``KernelCritic`` of ``out_dim = 1`` (``target_horizon`` 1 and ``dictionary_sweep`` 0).
    """

    fused_step = None

    def __init__(self, actor_network, critic_network, plant, **kwargs) -> None:
        super().__init__(actor_network, critic_network, plant, **kwargs)
        if critic_network.out_dim != 1:
            raise ValueError(f"KHDPLoss needs a value critic, KernelCritic(out_dim=1), got out_dim={critic_network.out_dim}")
        if self.target_horizon != 1:  # its target is the cost's, not a costate's: no model expansion of it
            raise ValueError(f"KHDPLoss takes target_horizon = 1 (a value critic's target), got {self.target_horizon}")
        if self.dictionary_sweep != 0:  # the sweep's target is a costate's
            raise ValueError(f"KHDPLoss takes dictionary_sweep = 0 (a value critic's target), got {self.dictionary_sweep}")

    def td_terms(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The RLS-TD step's ``(grad_cost, D)``: the applied action's cost ``c(x_t, u_t)`` ``(*S, *B, 1)`` and the
        identity (``V(x_t) ~ c + gamma V(x_{t+1})``): no model terms, no actor Jacobian."""
        k = self.tensor_keys
        return self.plant.cost(self.read(tensordict, k.observation), self.read(tensordict, k.action)).unsqueeze(-1), None

    def costate(self, x: torch.Tensor) -> torch.Tensor:
        """``dV/dx`` at ``x (*S, *B, n)`` by autograd through the kernel (:func:`value_gradient`)."""
        return value_gradient(self.critic_network, x)

    def costate_over(self, x: torch.Tensor, width: int) -> torch.Tensor:
        """:meth:`costate` (``width`` unused: no fused step)."""
        return self.costate(x)
