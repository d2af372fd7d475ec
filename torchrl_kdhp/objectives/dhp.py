"""DHPLoss: Dual Heuristic Programming with an MLP critic, the paper's baseline."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch.func import functional_call, vjp

from torchrl_kdhp.objectives.common import DualHeuristicLoss


class DHPLoss(DualHeuristicLoss):
    """DHP: an MLP costate critic and an MLP actor, both trained by gradient steps.

    The critic's loss is ``0.5 ||lambda(x_t) - target||^2`` with the fixed target
    ``dc/dx_t + gamma D(x_t)^T lambda(x_{t+1})`` (eqs. 13-14; the target carries no gradient), and
    ``loss_actor``'s gradient is eq. (19). Both are summed over the learning runs: one optimizer with a
    parameter group per network (the paper: learning rate 0.3 for both) steps every run independently.

    Args:
        actor_network (MLPActor or TensorDictModule wrapping one): the policy, batched over runs.
        critic_network (MLPCritic): ``lambda(x)``, batched over the same runs.
        plant (PlantModel): the learner's model.

    Keyword Args:
        gamma (float): discount. Default 0.95.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_env
        >>> from torchrl_kdhp.actors import MLPActor, make_actor_policy
        >>> from torchrl_kdhp.critics import MLPCritic
        >>> from torchrl_kdhp.objectives import DHPLoss
        >>> env = make_env("cartpole", batch_size=[3], seed=0)
        >>> actor, critic = MLPActor(in_dim=4, batch_shape=(3,)), MLPCritic(in_dim=4, batch_shape=(3,))
        >>> loss = DHPLoss(actor, critic, env.plant)
        >>> out = loss(env.rand_step(make_actor_policy(actor)(env.reset())))
        >>> (out["loss_actor"] + out["loss_critic"]).backward()
    """

    out_keys = ["loss_actor", "loss_critic", "td_residual", "dJ_du"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        terms = self.transition_terms(td)
        x = self.read(td, self.tensor_keys.observation).detach()
        lam = self.critic_network(x)
        with torch.no_grad():
            lam_next = self.no_cost_to_go(td, self.critic_network(self.read(td, ("next", self.tensor_keys.observation))))
        residual, loss_critic = self.costate_critic_loss(terms, lam, lam_next, mask)
        loss_actor, dJdu = self.actor_loss(terms, lam_next, mask)
        return TensorDict(self._metrics(loss_actor, loss_critic, residual, dJdu, mask), batch_size=[])

    def _metrics(self, loss_actor, loss_critic, residual, dJdu, mask) -> dict[str, torch.Tensor]:
        """The step's metrics: the two losses and, means over the learning runs, the TD residual's norm and
        eq. (19)'s ``dJ/du`` norm."""
        return {
            "loss_actor": loss_actor,
            "loss_critic": loss_critic,
            "td_residual": self.masked_mean(residual.detach().norm(dim=-1), mask),
            "dJ_du": self.masked_mean(dJdu.norm(dim=-1).detach(), mask),
        }

    def fused_step(
        self, x: torch.Tensor, u_applied: torch.Tensor, x_next: torch.Tensor, mask: torch.Tensor, width: int = 0,
        done: torch.Tensor | None = None, terminal: torch.Tensor | None = None,
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """The gradients of :meth:`forward`'s ``loss_actor + loss_critic`` in one tensor-only function (for
        ``torch.compile``; see :meth:`KDHPLoss.fused_step`): the critic's by a ``torch.func.vjp`` of its
        forward at ``x_t``, the actor's by :meth:`fused_transition`'s pullback. ``width`` and ``done`` are
        unused (:meth:`fused_width`'s 0; the MLP critic keeps no trace). Returns the gradient of each named parameter of the loss and the
        metrics of :meth:`forward` with ``actor_grad_norm``."""
        critic = self.critic_network
        terms, actor_pullback = self.fused_transition(x, u_applied)
        params = {k: p.detach() for k, p in critic.named_parameters()}
        lam, critic_pullback = vjp(lambda p: functional_call(critic, p, (x,)), params)
        lam_next = critic(x_next)
        if terminal is not None:  # no cost-to-go past a terminal state
            lam_next = torch.where(terminal.unsqueeze(-1), 0.0, lam_next)
        residual, loss_critic = self.costate_critic_loss(terms, lam, lam_next, mask)
        grads, loss_actor, dJdu = self.fused_actor_gradient(terms, actor_pullback, lam_next, mask)
        critic_grads = critic_pullback(torch.where(mask.unsqueeze(-1), -residual, 0.0))[0]
        grads |= {f"critic_network.{k}": g for k, g in critic_grads.items()}
        metrics = self._metrics(loss_actor, loss_critic, residual, dJdu, mask)
        metrics["actor_grad_norm"] = self.grad_norm(grads, mask)
        return grads, metrics
