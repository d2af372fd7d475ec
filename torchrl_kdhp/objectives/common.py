"""What DHP and KDHP share: the total derivatives of eqs. (13)-(14) and the actor's loss, eq. (19)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torch.func import functional_call, vjp, vmap
from torchrl.objectives.common import LossModule

from torchrl_kdhp.actors import MLPActor, policy_actor
from torchrl_kdhp.nets import any_part, diverged
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import BOOL, check


class _TensorKey:
    """What a cache of values computed from ``tensors`` must match: the same tensors (held, so that no other
    tensor can take their place) at the same versions (an in-place write such as ``x.mul_(5)`` bumps it)."""

    def __init__(self, *tensors: torch.Tensor) -> None:
        self.tensors = tensors
        self.versions = tuple(t._version for t in tensors)

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, _TensorKey) and len(other.tensors) == len(self.tensors)
            and all(a is b for a, b in zip(self.tensors, other.tensors)) and self.versions == other.versions
        )  # fmt: skip


def samples_first(loss: LossModule, tensordict: TensorDictBase, batch_shape: torch.Size, runs_first: bool,
                  owner: str) -> TensorDictBase:  # fmt: skip
    """``tensordict`` with batch ``(*S, *B)``, ``B = batch_shape`` (the runs of ``loss``'s ``owner`` network) last: a
    permuted view when ``runs_first`` (its batch is ``(*B, *S)``). A ``ValueError`` names the shapes otherwise."""
    B, shape = tuple(batch_shape), tuple(tensordict.batch_size)
    nb = len(B)
    ns = len(shape) - nb
    runs = shape[:nb] if runs_first else shape[ns:]
    if ns < 0 or runs != B:
        layout = "(*B, *S)" if runs_first else "(*S, *B)"
        other = "runs_first=False" if runs_first else "runs_first=True for TorchRL's [R, T] rollouts"
        raise ValueError(f"{type(loss).__name__} needs a tensordict of batch size {layout} with B = the {owner}'s "
                         f"batch_shape {B}, got {shape} (or build the loss with {other})")  # fmt: skip
    if runs_first and ns and nb:
        return tensordict.permute(*range(nb, nb + ns), *range(nb))
    return tensordict


def read_key(loss: LossModule, tensordict: TensorDictBase, key: NestedKey, remap: str) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` naming ``loss``, the key, the keys present and how to remap them
    (``loss.set_keys(<remap>)``)."""
    value = tensordict.get(key, None)
    if value is None:
        present = sorted(str(k) for k in tensordict.keys(include_nested=True, leaves_only=True))
        raise KeyError(f"{type(loss).__name__} needs the key {key!r} in its input tensordict, which has {present}; "
                       f"remap the loss's keys with loss.set_keys({remap})")  # fmt: skip
    return value


def value_gradient(critic: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, *, create_graph: bool = False) -> torch.Tensor:
    """``dV/dx`` of a value critic ``V: (*S, *B, n) -> (*S, *B, 1)`` at ``x``, by autograd: every run's ``V``
    depends on its own state only, so the gradient of the sum is each run's own. Detached, unless
    ``create_graph`` keeps its graph to the critic's parameters (a loss on the gradient itself, GDHP's)."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(critic(x).sum(), x, create_graph=create_graph)
    return grad


@dataclass
class TransitionTerms:
    """The model quantities of one transition, per run: the inputs of eqs. (13), (14) and (19).

    Attributes:
        u (Tensor | None): ``u(x_t)`` with the graph to the actor's parameters, ``(*B, m)``.
        D (Tensor | None): ``dx_{t+1}/dx_t = F + G du/dx``, eq. (14), ``(*B, n, n)``.
        G (Tensor): ``dx_{t+1}/du_t``, ``(*B, n, m)``.
        grad_cost (Tensor): the total derivative ``dc/dx_t + dc/du du/dx``, ``(*B, n)``.
        dcost_du (Tensor): ``dc/du_t``, ``(*B, m)``.
    """

    u: torch.Tensor | None
    D: torch.Tensor | None
    G: torch.Tensor
    grad_cost: torch.Tensor | None
    dcost_du: torch.Tensor


class DualHeuristicLoss(LossModule):
    """Base of :class:`DHPLoss` and :class:`KDHPLoss`: a costate critic ``lambda(x) ~ dV/dx`` and an actor.

    The plant model supplies ``F = dx'/dx`` and ``G = dx'/du`` (autograd, :meth:`PlantModel.jacobians`); the
    actor supplies ``du/dx`` (autograd). The next state is read from the transition (``("next",
    "observation")``), so the same loss learns on a simulated or on a "real" plant whose dynamics the model
    only approximates. Per-run quantities are summed over runs, so each run's parameters receive exactly
    their own gradient; runs where ``mask`` is False contribute nothing and do not learn.

    The input tensordict holds one transition per run (batch size ``B``, the actor's ``batch_shape``) or a
    batch of them: ``(*S, *B)`` (samples first), or ``(*B, *S)`` with ``runs_first=True``, the layout of
    TorchRL's ``env.rollout`` and collectors (``[R, T]``). The losses are then means over the samples (sums
    over the runs); a critic learned in closed form steps through the samples in order (time order for a
    rollout). The plant is referenced, not owned: the loss's ``.to()`` and ``state_dict`` leave it alone.

    Args:
        actor_network (MLPActor or TensorDictModule wrapping one): the policy ``u(x)``.
        critic_network (nn.Module): ``lambda(x)``, ``(*S, *B, n) -> (*S, *B, n)``.
        plant (PlantModel): the learner's model (never the real plant's hidden parameters).

    Keyword Args:
        gamma (float): discount in (0, 1]. Default 0.95 (Sec. IV-A).
        runs_first (bool): the tensordict's batch is ``(*B, *S)`` (TorchRL's rollouts) instead of ``(*S, *B)``.
            Default False.
        bootstrap_terminal (bool): True (the paper's protocol): a transition marked ``("next", "terminated")``
            is bootstrapped like any other, since the limits end a trial, not the dynamics. False: its target is
            the cost's derivative alone, no cost-to-go past a terminal state (as TorchRL's value estimators
            treat ``terminated``). Default True.
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads.

        Attributes:
            observation (NestedKey): the state ``x_t``. Default ``"observation"``; ``x_{t+1}`` is read from
                ``("next", observation)``.
            action (NestedKey): the applied action ``u_t``. Default ``"action"``.
            mask (NestedKey): optional bool ``(*B,)`` of runs that learn. Default ``"learn_mask"``; absent
                means all runs learn.
            done (NestedKey): whether the trajectory ends with the transition, read from ``("next", done)``
                (a critic's eligibility trace is cleared there). Default ``"done"``; absent means it does not.
            terminated (NestedKey): whether ``x_{t+1}`` is terminal, read from ``("next", terminated)`` (used
                with ``bootstrap_terminal=False``). Default ``"terminated"``; absent means it is not.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        mask: NestedKey = "learn_mask"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor_network: MLPActor | TensorDictModule,
        critic_network: nn.Module,
        plant: PlantModel,
        *,
        gamma: float = 0.95,
        runs_first: bool = False,
        bootstrap_terminal: bool = True,
    ) -> None:
        super().__init__()
        actor = policy_actor(actor_network)
        if actor is None:
            raise TypeError(f"actor_network must be an MLPActor (or a TensorDictModule of one), got {type(actor_network).__name__}")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        if actor.in_dim != plant.state_dim or actor.out_dim != plant.action_dim:
            raise ValueError(
                f"actor must map {plant.state_dim} states to {plant.action_dim} actions, "
                f"got {actor.in_dim} -> {actor.out_dim}"
            )
        self.actor_network = actor
        self.critic_network = critic_network
        self.__dict__["plant"] = plant  # referenced, not a submodule: .to() and state_dict leave the env's model alone
        self.gamma = float(gamma)
        self.runs_first = check("runs_first", runs_first, BOOL)
        self.bootstrap_terminal = check("bootstrap_terminal", bootstrap_terminal, BOOL)
        self._derivative_cache: tuple | None = None
        self._actor_cache: tuple | None = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys the loss reads (the mask, ``done`` and ``terminated`` ones are optional), as TorchRL's losses list them."""
        k = self.tensor_keys
        keys = {k.observation, k.action, k.mask, ("next", k.observation), ("next", k.done), ("next", k.terminated)}
        return sorted((unravel_key(key) for key in keys), key=str)

    def make_value_estimator(self, value_type=None, **hyperparams):
        """Refused: a dual heuristic critic learns the costate ``lambda(x) = dV/dx`` by its own TD rule, eq. (13),
        whose target needs the model's ``D`` (eq. 14); TorchRL's value estimators (TD0, TD(lambda), GAE) estimate
        the value ``V`` from rewards, which this loss never uses. Set ``gamma`` on the loss instead."""
        raise NotImplementedError(
            f"{type(self).__name__} has no value estimator: its critic learns the costate dV/dx by eq. (13), "
            "through the model's derivative D (eq. 14), not V from rewards; set its discount with gamma=..."
        )

    def samples_first(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict`` with batch ``(*S, *B)``: sample dims first, the runs (the actor's ``batch_shape``) last
        (a permuted view when ``runs_first``). A ``ValueError`` names the shapes when its batch has no ``B``."""
        return samples_first(self, tensordict, self.actor_network.batch_shape, self.runs_first, "actor")

    def no_cost_to_go(self, tensordict: TensorDictBase, lam_next: torch.Tensor) -> torch.Tensor:
        """``lambda(x_{t+1}) (*S, *B, n)``, 0 where :meth:`terminal` (no cost-to-go past a terminal state)."""
        terminal = self.terminal(tensordict)
        return lam_next if terminal is None else torch.where(terminal.unsqueeze(-1), 0.0, lam_next)

    def terminal(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Where ``x_{t+1}`` has no cost-to-go, bool ``(*S, *B)``: None with ``bootstrap_terminal`` (or no
        ``terminated`` key)."""
        if self.bootstrap_terminal:
            return None
        terminated = tensordict.get(("next", self.tensor_keys.terminated), None)
        return None if terminated is None else terminated.reshape(tensordict.batch_size)

    def read(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        """``tensordict[key]``, or a ``KeyError`` naming the key, the keys present and how to remap them."""
        return read_key(self, tensordict, key, "observation=..., action=...")

    def learn_mask(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The runs that learn on this transition, bool ``(*B,)`` (all of them when the mask key is absent)."""
        mask = tensordict.get(self.tensor_keys.mask, None)
        if mask is None:
            return torch.ones(tensordict.batch_size, dtype=torch.bool, device=tensordict.device)
        return mask.reshape(tensordict.batch_size)

    def trajectory_done(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Whether each run's trajectory ends with this transition, bool ``(*B,)`` (False where not given)."""
        done = tensordict.get(("next", self.tensor_keys.done), None)
        if done is None:
            return torch.zeros(tensordict.batch_size, dtype=torch.bool, device=tensordict.device)
        return done.reshape(tensordict.batch_size)

    def model_derivatives(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``F, G, dc/dx, dc/du`` at ``(x_t, u_t)``: they do not depend on the actor, so one computation
        serves both :meth:`update_critic` and :meth:`forward` on the same transition. The cache holds the
        tensors and the model's and their versions: a new tensor, or the same one written in place (a learned
        model's update), is computed afresh."""
        key = _TensorKey(x, u, *self.plant.buffers(), *self.plant.parameters())  # a learned model's step bumps its versions
        cached = self._derivative_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        F, G, dcdx, dcdu = self.plant.derivatives(x, u)  # eq. (14)'s model Jacobians at the applied action
        self._derivative_cache = (key, (F, G, dcdx, dcdu))
        return F, G, dcdx, dcdu

    def transition_terms(
        self, tensordict: TensorDictBase, *, need_D: bool = True, need_u: bool = True
    ) -> TransitionTerms:
        """Compute :class:`TransitionTerms` at ``x_t`` for all runs in one batched call.

        ``need_D=False`` skips ``du/dx`` (``D`` and ``grad_cost`` are then None): the actor's step needs
        neither. ``need_u=False`` returns ``u = None`` (a closed-form critic step needs only ``D``) and keeps
        ``u(x_t)`` for the next ``need_D=False`` call on the same transition, used if the actor has not
        stepped since. Either way one actor forward pass serves ``u`` and ``du/dx``.
        """
        x_t, u_applied = self.read(tensordict, self.tensor_keys.observation), self.read(tensordict, self.tensor_keys.action)
        F, G, dcdx, dcdu = self.model_derivatives(x_t, u_applied)
        x = x_t.detach()
        if not need_D:
            with torch.enable_grad():
                u = self._cached_u(x_t) if need_u else None
                if need_u and u is None:
                    u = self.actor_network(x)
            return TransitionTerms(u=u, D=None, G=G, grad_cost=None, dcost_du=dcdu)
        u, dudx = self.actor_network.forward_and_input_jacobian(x)  # dudx (*B, m, n)
        if not need_u:  # a closed-form critic step: keep u(x_t) and its graph for the actor's step on this transition
            self._actor_cache, u = (_TensorKey(x_t), self._actor_versions(), u), None
        D, grad_cost = self._through_actor(F, G, dcdx, dcdu, dudx)
        return TransitionTerms(u=u, D=D, G=G, grad_cost=grad_cost, dcost_du=dcdu)

    @staticmethod
    def _through_actor(F, G, dcdx, dcdu, dudx) -> tuple[torch.Tensor, torch.Tensor]:
        """``D = F + G du/dx`` (eq. 14) and the total ``dc/dx_t`` through ``u(x_t)``."""
        return F + G @ dudx, dcdx + (dcdu.unsqueeze(-2) @ dudx).squeeze(-2)

    def fused_transition(
        self, x: torch.Tensor, u_applied: torch.Tensor
    ) -> tuple[TransitionTerms, Callable[[torch.Tensor], dict[str, torch.Tensor]]]:
        """:meth:`transition_terms` in plain tensor operations for a ``fused_step`` (``torch.compile``).

        ``du/dx`` and the actor's parameter gradient come from one ``torch.func.vjp`` of the actor's
        :meth:`~torchrl_kdhp.actors.MLPActor.forward` ``(surrogate=True)`` (the straight-through derivative);
        ``u`` holds ``u(x_t)``'s value, without a graph. Returns the terms and the pullback that maps a
        cotangent ``dL/du (*B, m)`` to the gradient of each named actor parameter (``"actor_network." + name``).
        """
        actor = self.actor_network
        F, G, dcdx, dcdu = self.plant.derivatives_eager(x, u_applied)
        params = {k: p.detach() for k, p in actor.named_parameters()}
        u, pullback = vjp(lambda p, s: functional_call(actor, p, (s,), {"surrogate": True}), params, x)
        m = u.shape[-1]
        basis = torch.eye(m, dtype=u.dtype, device=u.device).view(m, *(1,) * (u.ndim - 1), m).expand(m, *u.shape)
        dudx = actor.at_bound(u, vmap(lambda cot: pullback(cot)[1])(basis).movedim(0, -2))  # (*B, m, n)
        D, grad_cost = self._through_actor(F, G, dcdx, dcdu, dudx)
        terms = TransitionTerms(u=actor.surrogate_value(u), D=D, G=G, grad_cost=grad_cost, dcost_du=dcdu)
        return terms, lambda cot: {f"actor_network.{k}": g for k, g in pullback(cot)[0].items()}

    def fused_width(self, full: bool = False) -> int:
        """The ``width`` argument of this loss's ``fused_step``, read before each call (a host sync): 0 here;
        :class:`KDHPLoss` gives its kernel critic's working block (``full``: one for any fill)."""
        return 0

    def fused_actor_gradient(
        self, terms: TransitionTerms, pullback: Callable, lam_next: torch.Tensor, mask: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """The gradient of :meth:`actor_loss` by ``pullback`` (of :meth:`fused_transition`): returns it, the
        loss's value and ``dJ/du``."""
        loss_actor, dJdu = self.actor_loss(terms, lam_next, mask)
        step = self.actor_network.step_cotangent(terms.u, dJdu)
        return pullback(torch.where(mask.unsqueeze(-1), step, 0.0)), loss_actor, dJdu

    def grad_norm(self, grads: dict[str, torch.Tensor], mask: torch.Tensor, prefix: str = "actor_network.") -> torch.Tensor:
        """``actor_grad_norm``: the mean over learning runs of each run's gradient norm over the parameters
        named ``prefix...`` in ``grads``."""
        nb = mask.ndim
        sq = sum(g.pow(2).flatten(nb).sum(-1) for k, g in grads.items() if k.startswith(prefix))
        return self.masked_mean(sq.sqrt(), mask)

    def _actor_versions(self) -> tuple[int, ...]:
        return tuple(p._version for p in self.actor_network.parameters())

    def _cached_u(self, x_t: torch.Tensor) -> torch.Tensor | None:
        """``u(x_t)`` kept by the critic step's :meth:`transition_terms` on the same transition, if neither
        ``x_t`` nor the actor's parameters have changed since (the cache is used once: its graph is freed by the
        backward). Without it (no critic step before, or another transition) ``u`` is computed afresh, so
        :meth:`forward` may be called alone or in any order."""
        cached, self._actor_cache = self._actor_cache, None
        if cached is not None and cached[0] == _TensorKey(x_t) and cached[1] == self._actor_versions():
            return cached[2]
        return None

    def actor_loss(self, terms: TransitionTerms, lam_next: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``loss_actor`` whose gradient is eq. (19): ``(dc/du + gamma lambda(x_{t+1})^T G) du/dtheta``.

        Returns the loss (summed over learning runs, averaged over samples) and ``dJ/du (*S, *B, m)``.
        """
        dJdu = terms.dcost_du + self.gamma * (lam_next.detach().unsqueeze(-2) @ terms.G).squeeze(-2)
        step = self.actor_network.step_cotangent(terms.u.detach(), dJdu.detach())  # dJdu itself but with bound_mode="projected"
        return self.masked_run_sum((terms.u * step).sum(-1), mask), dJdu

    def costate_critic_loss(
        self, terms: TransitionTerms, lam: torch.Tensor, lam_next: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The residual ``target - lambda(x_t)`` with the fixed target of eq. (13), ``dc/dx_t + gamma D^T
        lambda(x_{t+1})`` (``lam_next`` and the model terms carry no gradient), and its half squared norm
        summed over the learning runs (averaged over samples): DHP's critic loss, GDHP's costate part."""
        target = terms.grad_cost.detach() + self.gamma * (lam_next.detach().unsqueeze(-2) @ terms.D.detach()).squeeze(-2)
        residual = target - lam
        return residual, self.masked_run_sum(0.5 * residual.pow(2).sum(-1), mask)

    def masked_run_sum(self, per_run: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """:meth:`run_sum` of ``per_run (*S, *B)`` over the learning runs only (0 where ``mask`` is False)."""
        return self.run_sum(torch.where(mask, per_run, torch.zeros_like(per_run)))

    def run_sum(self, per_run: torch.Tensor) -> torch.Tensor:
        """A loss from per-transition values ``(*S, *B)``: the sum over the runs of the mean over the samples
        (so a run's gradient is its own, and does not grow with the batch)."""
        samples = per_run.shape[: per_run.ndim - len(self.actor_network.batch_shape)].numel()  # S: static under compile
        total = per_run.sum()
        return total if samples == 1 else total / samples

    def learned_tensors(self) -> dict[str, list[torch.Tensor]]:
        """The tensors learning writes, by the part that owns them (``"actor"``, ``"critic"``), each with the runs'
        batch dims first: the networks' parameters."""
        return {"actor": [*self.actor_network.parameters()], "critic": [*self.critic_network.parameters()]}

    def drop_caches(self) -> None:
        """Forget the model derivatives and actions cached for the last transition (e.g. after the batch of runs
        has changed: :meth:`~torchrl_kdhp.training.OnlineLearner.keep_runs_`)."""
        self._derivative_cache = self._actor_cache = None

    @torch.no_grad()
    def diverged_parts(self) -> dict[str, torch.Tensor]:
        """For each part of :meth:`learned_tensors`, whether each run's tensors have diverged, bool ``(*B,)``: an
        entry inf, NaN or beyond :func:`~torchrl_kdhp.nets.divergence_bound` (the next step's products would
        overflow). The protocol stops a run there and records which part diverged first."""
        nb = len(self.actor_network.batch_shape)
        parts = {name: diverged(tensors, nb) for name, tensors in self.learned_tensors().items()}
        return {name: bad for name, bad in parts.items() if bad is not None}

    @torch.no_grad()
    def finite_runs(self) -> torch.Tensor:
        """Whether no part of each run has diverged (:meth:`diverged_parts`), bool ``(*B,)``: a run where one has
        stops learning (its actions and critic targets would be NaN from the next step on)."""
        return ~any_part(self.diverged_parts(), self.actor_network.batch_shape)

    @staticmethod
    def masked_mean(value: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Mean of ``value (*B,)`` over the runs where ``mask``; 0 when none."""
        return torch.where(mask, value, torch.zeros_like(value)).sum() / mask.sum().clamp_min(1)

    def costate(self, x: torch.Tensor) -> torch.Tensor:
        """The critic's costate ``lambda(x) ~ dV/dx`` at ``x (*S, *B, n)``: its output (DHP, KDHP); a value
        critic's gradient (:class:`HDPLoss`)."""
        return self.critic_network(x)

    def update_critic(self, tensordict: TensorDictBase) -> TensorDictBase:
        """A closed-form critic step (KDHP); gradient critics (DHP) learn through ``loss_critic`` instead."""
        return TensorDict({}, batch_size=[])
