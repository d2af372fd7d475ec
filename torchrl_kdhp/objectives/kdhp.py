"""KDHPLoss: Kernel Dual Heuristic Programming (Xu et al., 2014, Sec. III)."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch.func import functional_call, vjp

from torchrl_kdhp.actors import MLPActor
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.nets import in_order
from torchrl_kdhp.objectives.common import DualHeuristicLoss
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE_INT, check


class KDHPLoss(DualHeuristicLoss):
    """KDHP: a kernel critic learned in closed form by kernel RLS-TD, an MLP actor by eq. (19).

    Presented in Xu, Lian, Zuo & He, "Kernel-Based Approximate Dynamic Programming for Real-Time Online
    Learning Control: An Experimental Study", IEEE TCST 22(1), 2014.

    :meth:`update_critic` is the critic's step (no optimizer, like :class:`~torchrl.objectives.RNDLoss`'s
    buffers): the ALD test may add ``x_t`` to each run's dictionary (eqs. 9-12), then one RLS-TD step moves
    ``lambda(x_t)`` towards ``dc/dx_t + gamma D(x_t)^T lambda(x_{t+1})`` (eqs. 13-17). :meth:`forward` gives
    ``loss_actor`` for the actor's optimizer; call it after :meth:`update_critic` on the same transition.

    Args:
        actor_network (MLPActor or TensorDictModule wrapping one): the policy, batched over runs.
        critic_network (KernelCritic): ``lambda(x)``, batched over the same runs.
        plant (PlantModel): the learner's model.

    Keyword Args:
        gamma (float): discount. Default 0.95.
        grow_dictionary (bool): run the ALD test on every ``x_t`` (online growth); ``False`` keeps a
            dictionary prebuilt with :meth:`KernelCritic.build_dictionary` (the paper's Step 1). Default True.
        actor_after (int): a run's actor learns only once its critic's dictionary holds at least this many
            elements (its critic learns from the first step); 0, the default: the actor learns from the first step.
        actor_on_dictionary (float): the weight of a second term of the actor's step, eq. (19) at every state of
            the run's dictionary (the states its critic has learned at) through the model, ``dJ/du = dc/du + gamma
            lambda(x')^T G`` with ``x' = f(x_i, u(x_i))``, averaged over the filled slots: a model-based actor
            step over the region the run has visited, beside the one at ``x_t``; once per :meth:`forward` (per
            transition online). 0, the default (the paper's): the actor steps at ``x_t`` only.
        target_horizon (int): the model steps in the critic's target. 1, the default (the paper's eq. 13):
            ``dc/dx_t + gamma D_t^T lambda(x_{t+1})``, bootstrapped on the critic one step ahead. ``H > 1``: the
            costate at ``x_{t+1}`` is expanded ``H - 1`` steps through the model under the current actor,
            ``mu_k = dc/dx_k + gamma D_k^T mu_{k+1}`` along the model's trajectory ``x_{k+1} = f(x_k, u(x_k))``
            from ``x_{t+1}`` (``dc/dx_k`` and ``D_k`` through the actor, as at ``x_t``), bootstrapped on
            ``lambda(x_{t+H})`` (:meth:`target_costate`): the bootstrap's weight in the target falls from
            ``gamma`` to ``gamma^H`` times the chain of ``D``'s. Where that chain grows (an unstable closed loop, as
            an untrained actor's on the double link) the expansion amplifies the critic's error by it, step after
            step (docs/results/critic_trace.md). The critic's ``td_mode`` must be ``"bootstrap"``; the actor's step
            (eq. 19) still reads ``lambda(x_{t+1})``.
        dictionary_sweep (float): the step size of a model-based sweep of the critic over its own dictionary after
            each RLS-TD step: at every filled slot's state ``x_i`` the one-step target ``T_i = dc/dx_i + gamma D_i^T
            lambda(f(x_i, u(x_i)))`` through the model under the current actor (``dc/dx_i`` and ``D_i`` through the
            actor, as at ``x_t``), and ``alpha_i += dictionary_sweep / d * (T_i - lambda(x_i))`` with ``d`` the run's
            fill (:meth:`sweep_dictionary`): one functional-gradient step on the squared TD residual at the
            dictionary's states, so that the costate goes on learning over the whole region the run has visited
            while its trials stay near the origin. It bootstraps at every state (the model's next states carry no
            failure signal). 0, the default (the paper's): off. The critic's ``td_mode`` must be ``"bootstrap"``. On
            the double link its targets, through the untrained actor's unstable closed loop, break learning, and
            it costs about ten times the learning step (docs/results/critic_trace.md).
        runs_first, bootstrap_terminal: the batch layout and the treatment of ``terminated``, as
            :class:`~torchrl_kdhp.objectives.DualHeuristicLoss` has them.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_env
        >>> from torchrl_kdhp.actors import MLPActor, make_actor_policy
        >>> from torchrl_kdhp.critics import KernelCritic
        >>> from torchrl_kdhp.kernels import GaussianKernel
        >>> from torchrl_kdhp.objectives import KDHPLoss
        >>> env = make_env("cartpole", batch_size=[3], seed=0)
        >>> actor = MLPActor(in_dim=4, batch_shape=(3,), odd=True)
        >>> critic = KernelCritic(kernel=GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=50,
        ...                       batch_shape=(3,))
        >>> loss = KDHPLoss(actor, critic, env.plant)
        >>> td = env.rand_step(make_actor_policy(actor)(env.reset()))
        >>> metrics = loss.update_critic(td)
        >>> loss(td)["loss_actor"].backward()
        >>> critic.size.tolist()
        [1, 1, 1]
    """

    out_keys = ["loss_actor", "dJ_du", "dict_size"]

    def __init__(
        self,
        actor_network: MLPActor | TensorDictModule,
        critic_network: KernelCritic,
        plant: PlantModel,
        *,
        gamma: float = 0.95,
        grow_dictionary: bool = True,
        actor_after: int = 0,
        actor_on_dictionary: float = 0.0,
        target_horizon: int = 1,
        dictionary_sweep: float = 0.0,
        runs_first: bool = False,
        bootstrap_terminal: bool = True,
    ) -> None:
        if not isinstance(critic_network, KernelCritic):
            raise TypeError(f"critic_network must be a KernelCritic, got {type(critic_network).__name__}")
        super().__init__(actor_network, critic_network, plant, gamma=gamma, runs_first=runs_first,
                         bootstrap_terminal=bootstrap_terminal)  # fmt: skip
        self.grow_dictionary = bool(grow_dictionary)
        self.actor_after = check("actor_after", actor_after, NON_NEGATIVE_INT)
        self.actor_on_dictionary = actor_on_dictionary
        self.target_horizon = check("target_horizon", target_horizon, POSITIVE_INT)
        if self.target_horizon > 1 and critic_network.td_mode != "bootstrap":
            raise ValueError(f"target_horizon = {self.target_horizon} needs the critic's td_mode='bootstrap' (LSTD's step "
                             f"needs the features of x_next), got td_mode={critic_network.td_mode!r}")  # fmt: skip
        self.dictionary_sweep = dictionary_sweep
        if self._sweeps and critic_network.td_mode != "bootstrap":
            raise ValueError(f"dictionary_sweep = {self.dictionary_sweep} needs the critic's td_mode='bootstrap' (LSTD's "
                             f"weights are its statistics' solution), got td_mode={critic_network.td_mode!r}")  # fmt: skip

    @property
    def actor_on_dictionary(self) -> float:
        """The weight of the actor's step at the dictionary's states (the constructor's ``actor_on_dictionary``)."""
        return self._actor_on_dictionary

    @actor_on_dictionary.setter
    def actor_on_dictionary(self, value: float) -> None:
        self._actor_on_dictionary = float(check("actor_on_dictionary", value, NON_NEGATIVE))
        # whether the term is on, a bool: a compiled step traces a float attribute as a symbolic float, and one that only
        # meets a Python comparison restarts the step's analysis to specialize it (seconds more compiling)
        self._on_dictionary = self._actor_on_dictionary > 0

    @property
    def dictionary_sweep(self) -> float:
        """The step size of the critic's sweep over its dictionary (the constructor's ``dictionary_sweep``)."""
        return self._dictionary_sweep

    @dictionary_sweep.setter
    def dictionary_sweep(self, value: float) -> None:
        self._dictionary_sweep = float(check("dictionary_sweep", value, NON_NEGATIVE))
        self._sweeps = self._dictionary_sweep > 0  # a bool for the compiled step, as ``_on_dictionary``

    def actor_mask(self, mask: torch.Tensor) -> torch.Tensor:
        """The runs whose actor steps: ``mask`` and, with ``actor_after``, a dictionary of at least that many elements."""
        return mask if self.actor_after == 0 else mask & (self.critic_network.size >= self.actor_after)

    def learned_tensors(self) -> dict[str, list[torch.Tensor]]:
        """The actor's parameters and the critic's weights ``alpha`` over its allocated slots (those ``K^-1`` and
        ``P`` hold, the filled ones among them; beyond the filled ``alpha`` stays exactly 0; no host sync to find
        the fill): its ``P`` and trace enter ``alpha`` at the next step, so a diverging ``P`` shows there
        (checking ``alpha`` alone keeps the test cheap)."""
        critic = self.critic_network
        return {"actor": [*self.actor_network.parameters()], "critic": [critic.alpha[..., : critic.allocated, :]]}

    @torch.no_grad()
    def update_critic(self, tensordict: TensorDictBase) -> TensorDictBase:
        """ALD growth and one kernel RLS-TD step for every learning run and transition; returns the mean TD
        residual norm. A batch of transitions per run is learned one transition after the other (in time order
        for a rollout), each an ALD test and then an RLS-TD step, as the protocol learns them online; ``D``
        (through the actor) is computed once for the batch, the actor not moving during the critic's steps."""
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        x = self.read(td, self.tensor_keys.observation)
        x_next = self.read(td, ("next", self.tensor_keys.observation))
        critic = self.critic_network

        def step(x, x_next, grad_cost, D, mask, done, terminal):
            if self.grow_dictionary:
                critic.add_to_dictionary(x, mask=mask)  # eqs. (9)-(12)
            lam_next = self.target_costate(x_next, critic.width()) if self.target_horizon > 1 else None
            residual = critic.td_update(x, x_next, grad_cost, D, gamma=self.gamma, mask=mask, done=done, terminal=terminal,
                                        lam_next=lam_next)  # eqs. (13)-(17)
            if self._sweeps:
                self.sweep_dictionary(critic.width(), mask)
            return residual

        samples = td.batch_size[: td.batch_dims - len(self.actor_network.batch_shape)]
        residual = in_order(samples, step, x, x_next, *self.td_terms(td), mask, self.trajectory_done(td), self.terminal(td))
        return TensorDict(self._critic_metrics(residual, mask), batch_size=[])

    def td_terms(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The RLS-TD step's ``(grad_cost, D)``: eq. (13)'s total derivatives through the actor (KHDP: the cost;
        ``u(x_t)`` is kept for the actor's step on the same transition)."""
        terms = self.transition_terms(tensordict, need_u=False)
        return terms.grad_cost, terms.D

    def _critic_metrics(self, residual: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """The critic step's metrics, means over the learning runs: ``td_residual`` (the norm of the TD
        residual before the step) and ``dict_size``."""
        return {
            "td_residual": self.masked_mean(residual.norm(dim=-1), mask),
            "dict_size": self.masked_mean(self.critic_network.size.to(residual.dtype), mask),
        }

    def _actor_metrics(self, loss_actor: torch.Tensor, dJdu: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """The actor step's metrics: ``loss_actor`` and, means over the learning runs, ``dJ_du`` (eq. 19's
        ``dJ/du`` norm) and ``dict_size``."""
        return {
            "loss_actor": loss_actor,
            "dJ_du": self.masked_mean(dJdu.norm(dim=-1).detach(), mask),
            "dict_size": self.masked_mean(self.critic_network.size.to(dJdu.dtype), mask),
        }

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = self.samples_first(tensordict)
        mask = self.learn_mask(td)
        terms = self.transition_terms(td, need_D=False)
        with torch.no_grad():
            lam_next = self.no_cost_to_go(td, self.costate(self.read(td, ("next", self.tensor_keys.observation))))
        actor_mask = self.actor_mask(mask)
        loss_actor, dJdu = self.actor_loss(terms, lam_next, actor_mask)
        if self._on_dictionary:
            B = self.actor_network.batch_shape
            width = self.critic_network.width()
            X, weight = self.dictionary_states(width)
            with torch.enable_grad():
                u = self.actor_network(X)  # its graph to the parameters
            step = self.dictionary_step(X, u.detach(), weight, actor_mask.reshape(-1, *B).any(0), width)
            loss_actor = loss_actor + (u * step).sum()
        return TensorDict(self._actor_metrics(loss_actor, dJdu, mask), batch_size=[])

    @torch.no_grad()
    def target_costate(self, x_next: torch.Tensor, width: int) -> torch.Tensor:
        """The costate at ``x_{t+1} (*B, n)`` the critic's target bootstraps on, ``(*B, n)``, over the critic's
        leading ``width`` slots: ``lambda(x_{t+1})`` at ``target_horizon`` 1; else ``mu_1`` of the model's trajectory
        ``x_1 = x_{t+1}``, ``x_{k+1} = f(x_k, u(x_k))`` under the current actor (its acting value, the bound applied)
        for ``H - 1`` steps, ``mu_H = lambda(x_H)`` and ``mu_k = dc/dx_k + gamma D_k^T mu_{k+1}`` (the total
        derivatives through the actor, :meth:`fused_transition`'s, at all the trajectory's states in one call).
        Tensor operations only, for a compiled step as for the eager one."""
        critic = self.critic_network
        if self.target_horizon == 1:
            return critic.evaluate(x_next, width)
        actor, plant = self.actor_network, self.plant
        xs = [x_next]
        for _ in range(self.target_horizon - 1):
            xs.append(plant.step(xs[-1], actor.act(xs[-1])))
        X = torch.stack(xs[:-1])  # (H - 1, *B, n)
        terms, _ = self.fused_transition(X, actor.act(X))
        mu = critic.evaluate(xs[-1], width)
        for k in range(self.target_horizon - 2, -1, -1):
            mu = terms.grad_cost[k] + self.gamma * (mu.unsqueeze(-2) @ terms.D[k]).squeeze(-2)
        return mu

    def costate_over(self, x: torch.Tensor, width: int) -> torch.Tensor:
        """:meth:`costate` on the critic's leading ``width`` slots, without shape checks (the fused step's form)."""
        return self.critic_network.evaluate(x, width)

    def dictionary_states(self, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The states of each run's dictionary over the leading ``width`` slots as samples, ``(width, *B, n)``, and
        their weights in ``actor_on_dictionary``'s term, ``(width, *B)``: that weight over the run's filled slots,
        0 in the others."""
        critic = self.critic_network
        nb = len(critic.batch_shape)
        fill = critic._fill[..., :width]
        weight = fill * (self.actor_on_dictionary / critic.count.clamp_min(1).to(fill.dtype)).unsqueeze(-1)
        return critic.points[..., :width, :].movedim(nb, 0), weight.movedim(nb, 0)

    def dictionary_step(self, X: torch.Tensor, u: torch.Tensor, weight: torch.Tensor, mask: torch.Tensor,
                        width: int) -> torch.Tensor:
        """The cotangent ``(width, *B, m)`` the actor's parameters pull back at the dictionary's states ``X`` with
        its actions ``u`` there (values, without a graph): eq. (19)'s ``dJ/du = dc/du + gamma lambda(x')^T G`` at
        the model's ``x' = f(X, u)`` (one ``torch.func.vjp`` of the model gives ``dc/du`` and ``G^T (gamma
        lambda(x'))`` together), projected as :meth:`~torchrl_kdhp.actors.MLPActor.step_cotangent` projects the
        transition's, times each state's ``weight``; zero for the runs not in ``mask (*B,)``."""
        plant = self.plant
        (x_next, cost), pullback = vjp(lambda a: (plant.step(X, a), plant.cost(X, a)), u)
        lam_next = self.costate_over(x_next, width)
        dJdu = pullback((self.gamma * lam_next, torch.ones_like(cost)))[0]
        return self.actor_network.step_cotangent(u, dJdu) * torch.where(mask, weight, 0.0).unsqueeze(-1)

    @torch.no_grad()
    def sweep_dictionary(self, width: int, mask: torch.Tensor) -> torch.Tensor:
        """``dictionary_sweep``'s step over the critic's leading ``width`` slots for the runs in ``mask (*B,)``, in
        place on ``alpha``: ``T_i = dc/dx_i + gamma D_i^T lambda(x_i')`` at each filled slot's state ``x_i``, with
        ``x_i' = f(x_i, u(x_i))`` and ``dc/dx_i``, ``D_i`` through the actor (:meth:`fused_transition`, at the
        actor's acting value ``u(x_i)``), then ``alpha_i += dictionary_sweep / d (T_i - lambda(x_i))`` (``d`` the
        run's fill); unfilled slots stay 0. Returns the residual ``T - lambda`` at the slots, ``(width, *B, n)`` (0
        at unfilled slots). Tensor operations only, for a compiled step as for the eager one."""
        critic, actor = self.critic_network, self.actor_network
        nb = len(critic.batch_shape)
        X = critic.points[..., :width, :].movedim(nb, 0)  # (width, *B, n)
        u = actor.act(X)
        terms, _ = self.fused_transition(X, u)
        lam_next = critic.evaluate(self.plant.step(X, u), width)
        target = terms.grad_cost + self.gamma * (lam_next.unsqueeze(-2) @ terms.D).squeeze(-2)
        fill = critic._fill[..., :width].movedim(nb, 0).unsqueeze(-1)  # (width, *B, 1)
        residual = (target - critic.evaluate(X, width)) * fill
        rate = torch.where(mask, self.dictionary_sweep / critic.count.clamp_min(1).to(residual.dtype), 0.0)
        critic.alpha[..., :width, :] += (rate.unsqueeze(-1) * residual).movedim(0, nb)
        return residual

    def fused_width(self, full: bool = False) -> int:
        """The critic's filled block plus the one slot the ALD test may fill (the ``width`` of :meth:`fused_step`),
        at least 2 (an empty dictionary's width of 1 would give a compiled step a graph of its own: dynamo
        specializes sizes 0 and 1); ``full``: its whole capacity, a width for any fill (the unfilled slots are
        inert)."""
        critic = self.critic_network
        if full:
            critic.reserve(critic.capacity)
            return critic.capacity
        return max(critic.width(extra=1), min(2, critic.capacity))

    def fused_step(
        self, x: torch.Tensor, u_applied: torch.Tensor, x_next: torch.Tensor, mask: torch.Tensor, width: int,
        done: torch.Tensor | None = None, terminal: torch.Tensor | None = None, *, defer_kinv: bool = False,
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """:meth:`update_critic` and the actor's gradient of :meth:`forward` in one tensor-only function.

        The same step as the two calls, written for ``torch.compile`` to fuse (no TensorDicts, no autograd
        engine, no data-dependent branch): :meth:`fused_transition` gives the terms and the actor's pullback,
        the critic runs :meth:`KernelCritic.ald_step` and :meth:`KernelCritic.td_step` on the leading
        ``width`` slots (:meth:`fused_width`, read before the call), in place.
        :class:`~torchrl_kdhp.training.OnlineLearner` uses it with ``compile=True``; tests compare it with
        the two-call path.

        Args:
            x, u_applied, x_next: the transition, ``(*B, n)``, ``(*B, m)``, ``(*B, n)``.
            mask: bool ``(*B,)``, the runs that learn.
            width: the critic slots to work on.
            done: bool ``(*B,)``, the trajectories that end with this transition (:meth:`trajectory_done`).
            terminal: bool ``(*B,)`` or None, the next states with no cost-to-go (:meth:`terminal`).
            defer_kinv: K^-1's rank-1 update of the runs that add an element kept apart from the ALD test
                (:meth:`KernelCritic.ald_step`'s ``defer``; with ``growth="zero"``, whose TD step does not read
                K^-1; ignored with ``"krls"``), so that the step does not rewrite every run's K^-1 on every step:
                applied at the step's end where the critic's block kernel runs
                (:meth:`KernelCritic.applies_pending_in_step`: an op in a compiled step's graph that touches only
                the runs that added), else left to :meth:`finish_fused_step`.
                :class:`~torchrl_kdhp.training.OnlineLearner` defers.

        Returns:
            The gradient of ``loss_actor`` for each named parameter of the loss (``"actor_network.W1"``, ...),
            and the metrics of :meth:`update_critic` and :meth:`forward` (``td_residual``, ``dict_size``,
            ``loss_actor``, ``dJ_du``) with ``actor_grad_norm``.
        """
        critic = self.critic_network
        terms, pullback = self.fused_transition(x, u_applied)
        defer = defer_kinv and critic.growth == "zero" and self.grow_dictionary
        if self.grow_dictionary:
            critic.ald_step(x, width, mask, defer=defer)  # eqs. (9)-(12)
        target = self.target_costate(x_next, width) if self.target_horizon > 1 else None
        residual = critic.td_step(x, x_next, terms.grad_cost, terms.D, self.gamma, mask, width, done, terminal, target)  # eqs. (13)-(17)
        if defer and critic.applies_pending_in_step():  # the deferred K^-1 update here, after the TD step
            critic.apply_deferred()
        if self._sweeps:
            self.sweep_dictionary(width, mask)
        lam_next = critic.evaluate(x_next, width)
        if terminal is not None:
            lam_next = torch.where(terminal.unsqueeze(-1), 0.0, lam_next)
        actor_mask = self.actor_mask(mask)
        grads, loss_actor, dJdu = self.fused_actor_gradient(terms, pullback, lam_next, actor_mask)
        if self._on_dictionary:  # forward's second term, by the actor's vjp at the dictionary's states
            actor = self.actor_network
            X, weight = self.dictionary_states(width)
            params = {k: p.detach() for k, p in actor.named_parameters()}
            u, pull = vjp(lambda p: functional_call(actor, p, (X,), {"surrogate": True}), params)
            step = self.dictionary_step(X, actor.surrogate_value(u), weight, actor_mask, width)
            extra = pull(step)[0]
            grads = {k: g + extra[k.removeprefix("actor_network.")] for k, g in grads.items()}
            loss_actor = loss_actor + (actor.surrogate_value(u) * step).sum()
        metrics = self._critic_metrics(residual, mask) | self._actor_metrics(loss_actor, dJdu, mask)
        metrics["actor_grad_norm"] = self.grad_norm(grads, mask)
        return grads, metrics

    def finish_fused_step(self) -> None:
        """Complete a :meth:`fused_step` called with ``defer_kinv``: the K^-1 update of the runs that added an
        element (:meth:`KernelCritic.apply_deferred`, eager) where the step could not apply it itself; a no-op
        after any other step."""
        critic = self.critic_network
        if not critic.applies_pending_in_step():
            critic.apply_deferred()
