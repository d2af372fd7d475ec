"""The paper's online protocol (Sec. IV): trials and runs, batched over independent runs."""
from __future__ import annotations

import functools
import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.optim.optimizer as _optim
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential

from torchrl_kdhp.actors import GaussianExploration
from torchrl_kdhp._compile import call_compiled, compile_step, declared_sizes, mark_sizes
from torchrl_kdhp.envs import PendulumEnv, RealPendulumEnv
from torchrl_kdhp.objectives import DualHeuristicLoss
from torchrl_kdhp.models import LearnedModel
from torchrl_kdhp.nets import any_part, diverged, keep_optimizer_runs_, keep_runs_
from torchrl_kdhp.validation import NON_NEGATIVE_INT, check, positive


def plain_sgd_problem(optimizer: torch.optim.Optimizer) -> str | None:
    """Why ``optimizer``'s step is not plain SGD, ``p -= lr * p.grad`` for each parameter with a gradient, or None if
    it is: a ``torch.optim.SGD`` without momentum, weight decay, dampening, nesterov, maximize, a tensor rate or
    the foreach / fused kernels (on the CPU its step is then ``p.add_(p.grad, alpha=-lr)``, parameter by parameter)."""
    if type(optimizer) is not torch.optim.SGD:
        return f"the optimizer {type(optimizer).__name__}"
    for group in optimizer.param_groups:
        extra = {k: group[k] for k in ("momentum", "weight_decay", "dampening") if group[k]}
        extra |= {k: group[k] for k in ("nesterov", "maximize", "foreach", "fused", "differentiable") if group.get(k)}
        if extra or isinstance(group["lr"], torch.Tensor):
            return f"{extra or {'lr': group['lr']}}"
    return None


def _sgd_step(optimizer: torch.optim.SGD) -> None:
    """``optimizer.step()`` for plain SGD (:func:`plain_sgd_problem`) without its wrappers (about 20 us a call
    here): the same ``p.add_(p.grad, alpha=-lr)`` per parameter, so the same numbers bitwise."""
    with torch.no_grad():
        for group in optimizer.param_groups:
            lr = group["lr"]
            for p in group["params"]:
                if p.grad is not None:
                    p.add_(p.grad, alpha=-lr)


def _step_hooks(optimizer: torch.optim.Optimizer) -> bool:
    """Whether any step hook (the optimizer's own or a global one) would run around ``optimizer.step()``; True too
    where this torch keeps them under other names than torch 2.13's (then the learner calls ``step()`` itself)."""
    hooks = [getattr(optimizer, "_optimizer_step_pre_hooks", None), getattr(optimizer, "_optimizer_step_post_hooks", None),
             getattr(_optim, "_global_optimizer_pre_hooks", None), getattr(_optim, "_global_optimizer_post_hooks", None)]
    return any(h is None or len(h) > 0 for h in hooks)


class OnlineLearner:
    """One learning step per control period: the critic's closed-form step, then one optimizer step.

    ``learn(td)`` runs ``loss.update_critic(td)`` (KDHP's RLS-TD; nothing for DHP), then steps the optimizer
    on the sum of the loss's ``loss_*`` entries (KDHP: ``loss_actor``; DHP: ``loss_actor + loss_critic``).
    Use an elementwise optimizer (SGD, Adam) so runs stay independent; runs masked out by the loss's mask
    key get zero gradients and, with plain SGD, stay bitwise unchanged. A loss whose plant is a
    :class:`~torchrl_kdhp.models.LearnedModel` (``model=learned``) has it updated on each transition
    first (:meth:`~torchrl_kdhp.models.LearnedModel.update`, eager), so the critic and the actor learn
    on it through the model that transition has just taught.

    With ``compile=True`` and a loss that has a ``fused_step`` (:class:`~torchrl_kdhp.objectives.KDHPLoss`,
    :class:`~torchrl_kdhp.objectives.DHPLoss`), the critic's step (DHP: its gradient) and the actor's
    gradient run as one ``torch.compile``d function instead; the optimizer still steps eagerly. KDHP's
    numbers are the eager ones to rounding; DHP's critic amplifies rounding differences over thousands of
    steps (tests/test_speed_equivalence.py, docs/benchmarks.md). ``fused``
    (default: ``compile``) picks that function without compiling it when ``compile=False`` (slower than the
    two calls in eager mode; for tests and debugging). The width of the critic's block is a dynamic size, so
    the graph is compiled about three times in a run (widths 1, 2, then any), each a few seconds. If
    compilation fails the learner warns once and stays eager (:attr:`fused_step` is then None). A kernel
    critic's K^-1 update (the ALD test's, eqs. 9-12) is kept apart from the ALD test and applied to the runs that
    added an element only (``KDHPLoss.fused_step``'s ``defer_kinv``: at the step's end on the critic's block
    kernel, else eagerly after it): on most steps no run adds.
    ``compiler`` (default :func:`~torchrl_kdhp._compile.compile_step`) compiles the fused step, and the
    divergence check the protocol calls after each step (:meth:`diverged_parts`) when ``compile``. The
    compiled step does not re-check the loss's attributes (gamma, the critic's capacity, ...) on each call:
    build a new learner after changing them. ``actor_max_grad_norm`` (default None: off) scales each run's actor
    gradient down to at most that norm before the optimizer's step (the reported ``actor_grad_norm`` is the
    gradient's own): a bound on each step of the actor, whatever the costate it descends (its weights still
    follow a critic whose own weights diverge: docs/results/critic_trace.md). ``actor_lr_warmup`` (default 0: off)
    ramps the rate of the optimizer's actor groups linearly over that many learning steps, ``lr min(1, (t + 1) / N)``
    at step ``t`` (:attr:`scheduler`, a ``LambdaLR`` stepped after each optimizer step; one schedule for the batch:
    its runs start together).
    """

    def __init__(
        self, loss: DualHeuristicLoss, optimizer: torch.optim.Optimizer, *, compile: bool = False, fused: bool | None = None,
        compiler: Callable[[Callable], Callable] = compile_step, actor_max_grad_norm: float | None = None,
        actor_lr_warmup: int = 0,
    ) -> None:
        self.loss = loss
        self.optimizer = optimizer
        self.actor_max_grad_norm = None if actor_max_grad_norm is None else positive("actor_max_grad_norm", actor_max_grad_norm)
        self.actor_lr_warmup = check("actor_lr_warmup", actor_lr_warmup, NON_NEGATIVE_INT)
        self.scheduler = self._warmup_schedule() if self.actor_lr_warmup else None
        plant = getattr(loss, "plant", None)
        self.model = plant if isinstance(plant, LearnedModel) else None  # identified online: updated first on each transition
        loss_step = getattr(loss, "fused_step", None)
        # a kernel critic's K^-1 updated for the runs that added only (fused_step's defer_kinv, finish_fused_step)
        self._defer = loss_step is not None and "defer_kinv" in inspect.signature(loss_step).parameters
        step = self._fused_step_bounded if loss_step is not None and (compile if fused is None else fused) else None
        self._fused = compiler(step) if step is not None and compile else step
        if step is not None and compile:  # before the policy's first compiled call: the actor it shares is marked
            mark_sizes(self.varying_sizes(()))
        # the divergence check the protocol runs after each step, compiled too (eagerly a dozen small operations)
        self._check = compiler(loss.diverged_parts) if step is not None and compile else None

    def _warmup_schedule(self) -> torch.optim.lr_scheduler.LambdaLR:
        """``actor_lr_warmup``'s schedule (TorchRL's and PyTorch's way: an ``LRScheduler`` stepped after each
        optimizer step): the rate of the optimizer's groups that hold the actor's parameters is ``lr min(1, (t + 1)
        / actor_lr_warmup)`` at learning step ``t``; other groups (DHP's critic) keep theirs."""
        actor = {id(p) for p in self.loss.actor_network.parameters()}
        groups = [any(id(p) in actor for p in g["params"]) for g in self.optimizer.param_groups]
        if not any(groups):
            raise ValueError("actor_lr_warmup needs the actor's parameters in the optimizer; none of its groups holds them")
        n = self.actor_lr_warmup
        ramp = lambda t: min(1.0, (t + 1) / n)  # noqa: E731
        return torch.optim.lr_scheduler.LambdaLR(self.optimizer, [ramp if g else (lambda t: 1.0) for g in groups])

    def _optimizer_step(self) -> None:
        """The optimizer's step (plain SGD without hooks or a schedule: its arithmetic alone, :func:`_sgd_step`),
        then the schedule's."""
        opt = self.optimizer
        if self.scheduler is None and plain_sgd_problem(opt) is None and not _step_hooks(opt):
            _sgd_step(opt)
        else:
            opt.step()
            if self.scheduler is not None:
                self.scheduler.step()

    def _fused_step_bounded(self, x, u_applied, x_next, mask, width, done=None, terminal=None, *, defer: bool = True):
        """The loss's ``fused_step`` (a kernel critic's with ``defer_kinv=True`` unless not ``defer``:
        :meth:`_step_fused` calls its ``finish_fused_step`` after it), then each run's actor gradient bounded by
        ``actor_max_grad_norm`` (:meth:`clip_actor_grads`, in the compiled graph: eagerly it was some twenty small
        operations a step; the exported step, ``torchrl_kdhp.training.export``, traces it with ``defer=False``).
        A learner's own function, for the compiler to compile (its arguments named as the loss's, for the guards
        :func:`~torchrl_kdhp._compile.compile_step` keeps)."""
        kw = {"defer_kinv": True} if self._defer and defer else {}
        grads, metrics = self.loss.fused_step(x, u_applied, x_next, mask, width, done, terminal, **kw)
        if self.actor_max_grad_norm is not None:
            self.clip_actor_grads([g for k, g in grads.items() if k.startswith("actor_network.")])
        return grads, metrics

    @property
    def fused_step(self) -> Callable | None:
        """The fused (maybe compiled) step in use, or None: the two calls (none asked for, or compiling failed)."""
        return self._fused

    def learn(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        """One learning step on a transition; returns the loss's metrics and ``actor_grad_norm``, the
        mean over learning runs of each run's actor-parameter gradient norm (eq. 19's step before the rate)."""
        one_transition = tensordict.batch_size == self.loss.actor_network.batch_shape
        if self.model is not None:
            self._learn_model(tensordict)
        if self._fused is not None and one_transition:  # the fused step is written for one transition per run
            metrics = self._learn_fused(tensordict)
            if metrics is not None:
                return metrics
        metrics = dict(self.loss.update_critic(tensordict).items())
        out = self.loss(tensordict)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=False)
        total.backward()
        norm = self.clip_actor_grads([p.grad for p in self.loss.actor_network.parameters()])
        self._optimizer_step()
        metrics.update((k, v.detach()) for k, v in out.items())
        mask = self.loss.learn_mask(self.loss.samples_first(tensordict))
        metrics["actor_grad_norm"] = self.loss.masked_mean(norm, mask)
        return metrics

    def clip_actor_grads(self, grads: list[torch.Tensor]) -> torch.Tensor:
        """Each run's norm over the actor's gradients ``grads`` (one per actor parameter, run dims first), ``(*B,)``;
        with ``actor_max_grad_norm``, each run's gradients are first scaled (in place) to at most that norm (the
        norm returned is the one before). Per run, so runs stay independent."""
        nb = len(self.loss.actor_network.batch_shape)
        norm = sum(g.pow(2).flatten(nb).sum(-1) for g in grads).sqrt()
        if self.actor_max_grad_norm is not None:
            scale = (self.actor_max_grad_norm / norm.clamp_min(torch.finfo(norm.dtype).tiny)).clamp(max=1.0)
            for g in grads:
                g.mul_(scale.view(*scale.shape, *(1,) * (g.ndim - scale.ndim)))
        return norm

    def keep_runs_(self, index: torch.Tensor, also: tuple[torch.nn.Module, ...] = ()) -> None:
        """Keep only the runs ``index`` (a 1-D LongTensor of the actor's runs), in place: the loss's per-run
        modules (actor, critic, learned model), the optimizer's per-run state and the per-run modules of
        ``also`` (the acting policy, which shares the actor), each narrowed once. The remaining runs learn on as
        they would have in the whole batch; a compiled step's graph serves any smaller batch (its runs are
        symbolic: :meth:`varying_sizes`), a single run gets one more."""
        shape = self.loss.actor_network.batch_shape
        if len(shape) != 1:
            raise ValueError(f"keep_runs_ needs a 1-D batch of runs, got the actor's batch shape {tuple(shape)}")
        keep_optimizer_runs_(self.optimizer, index, shape[0])
        keep_runs_([self.loss, *([] if self.model is None else [self.model]), *also], index)
        drop = getattr(self.loss, "drop_caches", None)
        if drop is not None:
            drop()

    def _learn_fused(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor] | None:
        loss, keys = self.loss, self.loss.tensor_keys
        return self._step_fused(
            loss.read(tensordict, keys.observation), loss.read(tensordict, keys.action),
            loss.read(tensordict, ("next", keys.observation)), loss.learn_mask(tensordict),
            loss.trajectory_done(tensordict), loss.terminal(tensordict),
            eager=lambda *a: None,  # compiling failed: this and later steps run the two calls
        )  # fmt: skip

    @torch.no_grad()
    def diverged_parts(self) -> dict[str, torch.Tensor]:
        """The loss's :meth:`~torchrl_kdhp.objectives.common.DualHeuristicLoss.diverged_parts` (actor, critic)
        and, with a learned model, ``"model"``: whether each run's part has diverged (inf, NaN, or past
        :func:`~torchrl_kdhp.nets.divergence_bound`), bool ``(*B,)`` each."""
        loss = self.loss
        if self._check is None:
            parts = dict(loss.diverged_parts())
        else:  # the fused step's sizes (runs, a kernel critic's allocation) symbolic: one graph for every growth and batch
            key = (tuple(loss.actor_network.batch_shape), getattr(loss.critic_network, "allocated", None))
            parts = dict(call_compiled(self, "_check", loss.diverged_parts, key=key, sizes=self.varying_sizes))
        if self.model is not None:
            bad = diverged(self.model.learned_tensors(), len(self.model.batch_shape))
            if bad is not None:
                parts["model"] = bad
        return parts

    def _learn_model(self, tensordict: TensorDictBase) -> None:
        """The learned model's step on the transitions (their samples in order), before the critic and actor use it."""
        loss, keys = self.loss, self.loss.tensor_keys
        td = loss.samples_first(tensordict)
        self.model.update(loss.read(td, keys.observation), loss.read(td, keys.action),
                          loss.read(td, ("next", keys.observation)), loss.learn_mask(td))  # fmt: skip

    def learn_tensors(
        self, x: torch.Tensor, u: torch.Tensor, x_next: torch.Tensor, *, mask: torch.Tensor | None = None,
        done: torch.Tensor | None = None, terminal: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """One learning step on a transition given as plain tensors: the real-time path (no TensorDict).

        ``x (*B, n)``, ``u (*B, m)`` (the applied action), ``x_next (*B, n)``, with ``B`` the actor's batch
        shape; ``mask`` (bool ``B``, default all) the runs that learn, ``done`` (default none) where a
        trajectory ends with this transition (the kernel critic's traces are cleared), ``terminal`` where
        ``x_next`` has no cost-to-go (default: bootstrap, the paper's protocol). The same fused step as
        :meth:`learn` with ``compile`` or ``fused`` (bitwise the same numbers: tests/test_realtime.py),
        compiled where the learner compiled it, else eager. Needs a loss with a ``fused_step``.
        """
        if getattr(self.loss, "fused_step", None) is None:
            raise TypeError(f"learn_tensors needs a loss with a fused_step (KDHPLoss, DHPLoss), got {type(self.loss).__name__}")
        shape = tuple(self.loss.actor_network.batch_shape)
        if tuple(x.shape[:-1]) != shape or x.shape != x_next.shape or tuple(u.shape[:-1]) != shape:
            raise ValueError(f"learn_tensors needs x and x_next (*B, n) and u (*B, m) with B = the actor's batch shape "
                             f"{shape}, got {tuple(x.shape)}, {tuple(x_next.shape)} and {tuple(u.shape)}")  # fmt: skip
        mask = torch.ones(shape, dtype=torch.bool, device=x.device) if mask is None else mask
        done = torch.zeros(shape, dtype=torch.bool, device=x.device) if done is None else done
        if self.model is not None:
            self.model.update(x, u, x_next, mask)
        return self._step_fused(x, u, x_next, mask, done, terminal, eager=self._fused_step_bounded)

    def varying_sizes(self, args: tuple) -> list[tuple[torch.Tensor, tuple[int, ...]]]:
        """What the compiled fused step takes as symbolic (:func:`~torchrl_kdhp._compile.call_compiled`'s ``sizes``):
        the runs' dims of its tensor arguments ``args``, and of the loss's parameters and buffers the dims their
        modules declare (:func:`~torchrl_kdhp._compile.declared_sizes`: the runs, a kernel critic's allocation).
        So the step compiles once for every batch of runs, width and allocation (and once more for a single
        run, whose size 1 dynamo specializes)."""
        return declared_sizes([self.loss], args, tuple(range(len(self.loss.actor_network.batch_shape))))

    def _step_fused(self, x, u, x_next, mask, done, terminal, *, eager: Callable) -> dict[str, torch.Tensor] | None:
        """The fused step (compiled if asked; ``eager(*args)`` if compiling failed), then the optimizer's step."""
        loss = self.loss
        args = (x.detach(), u.detach(), x_next.detach(), mask, loss.fused_width(), done, terminal)
        with torch.no_grad():  # a kernel critic's K^-1 and P grow with its dictionary: their size keys the graph
            out = call_compiled(self, "_fused", eager, *args, key=getattr(loss.critic_network, "allocated", None),
                                sizes=self.varying_sizes)
        if out is None:
            return None
        finish = getattr(loss, "finish_fused_step", None)
        if finish is not None:
            finish()
        grads, metrics = out  # the actor's gradients already bounded (_fused_step_bounded)
        for name, p in loss.named_parameters():
            p.grad = grads.get(name)  # a trainable kernel critic's alpha: learned in closed form, no gradient
        self._optimizer_step()
        return metrics


@dataclass
class ProtocolState:
    """Per-run counters, each ``(R,)``: trials ended, interaction steps, current trial length, outcome, the
    step at which the run's learning diverged (``-1``: it did not) and, per run, the parts that diverged then
    (``diverged_parts``: ``"actor"``, ``"critic"``, ``"model"``), and ``act_s``, the wall time of the policy's
    calls while the run learned (one call acts for all the learning runs). ``successes`` counts a run's
    successful trials; ``success_trials`` and ``success_steps`` are its trials and steps at its first success
    (``-1`` before it): the protocol's measure, where a run learns on past its first success."""

    trials: torch.Tensor
    steps: torch.Tensor
    trial_length: torch.Tensor
    success: torch.Tensor
    finished: torch.Tensor
    wall_s: torch.Tensor
    diverged_step: torch.Tensor
    act_s: torch.Tensor
    successes: torch.Tensor | None = None
    success_trials: torch.Tensor | None = None
    success_steps: torch.Tensor | None = None
    trial_lengths: list[list[int]] = field(default_factory=list)
    diverged_parts: list[list[str]] = field(default_factory=list)
    rows: torch.Tensor | None = None

    def positions(self, idx: torch.Tensor) -> torch.Tensor:
        """Where the runs ``idx`` (indices of the ``R`` runs) sit in the learner's and the policy's batch now:
        ``idx`` itself until the batch shrinks (``rows``, the runs still in it in their order, is None until then)."""
        if self.rows is None:
            return idx
        where = torch.full((len(self.steps),), -1, dtype=torch.long, device=self.rows.device)
        where[self.rows] = torch.arange(len(self.rows), device=self.rows.device)
        pos = where[idx.to(where.device)]
        if bool((pos < 0).any()):
            raise IndexError(f"runs {idx[pos < 0].tolist()} have left the batch (only the runs in `rows` are in it)")
        return pos

    def divergence(self, i: int) -> str | None:
        """Why run ``i`` stopped early, or None: which part's learned tensors diverged first (inf, NaN, or past
        :func:`~torchrl_kdhp.nets.divergence_bound`), and at which step."""
        step = int(self.diverged_step[i])
        if step < 0:
            return None
        parts = " and ".join(self.diverged_parts[i]) or "learned weights"
        return (f"{parts} diverged at step {step}, in trial {int(self.trials[i]) + 1} (an entry inf, NaN or past "
                f"the square root of the dtype's largest value, where the next step's products overflow); the run "
                f"was stopped")  # fmt: skip


def run_protocol(
    env: PendulumEnv,
    policy: TensorDictModuleBase,
    learner: OnlineLearner | None,
    *,
    max_trials: int = 200,
    max_total_steps: int | None = None,
    success_trials: int = 1,
    on_finished: Callable[[torch.Tensor, ProtocolState], None] | None = None,
    on_step: Callable[[int, dict[str, torch.Tensor], ProtocolState], None] | None = None,
    shrink: float | None = None,
    on_shrink: Callable[[ProtocolState], None] | None = None,
    tensor_loop: bool | None = None,
) -> ProtocolState:
    """Learn online on all ``R = env.batch_size[0]`` runs at once until every run has finished.

    A trial ends when the env terminates (a pole or the cart out of its limits: failure) or truncates
    (``env.max_steps`` steps balanced: success); the env resets that run on its own and learning carries
    on into its next trial. A run finishes at its first successful trial (its ``success_trials``-th with
    ``success_trials > 1``: it learns on past its first, from the next trials' fresh initial states) or after
    ``max_trials`` trials; from then on it no longer learns (its mask is False) while the others go on. ``max_total_steps`` caps
    the loop (runs still going then count as unsuccessful). A run whose learned tensors diverge (inf, NaN, or
    past :func:`~torchrl_kdhp.nets.divergence_bound`: ``learner.diverged_parts()``, checked after every step)
    finishes there, unsuccessful, with the step in ``diverged_step`` and the parts that diverged (actor, critic,
    model) in ``diverged_parts``: its trials would fail at once from then on.

    Args:
        env: the batched environment, ``batch_size == (R,)``.
        policy: the acting policy (the learner's actor, or a fixed controller).
        learner: the learning step, or ``None`` for a fixed policy (LQR).
        max_trials: trials per run. Default 200 (Sec. IV).
        max_total_steps: optional cap on control periods.
        success_trials: the successful trials a run learns through before it finishes. Default 1 (Sec. IV:
            a run stops at its first). A run is successful from its first; ``state.success_trials`` and
            ``state.success_steps`` keep its trials and steps then, ``state.trials`` and ``state.steps`` go on.
        on_finished: called with the indices of the runs that just finished (and the state), as they
            finish: the place to evaluate, record and checkpoint them.
        on_step: called after every step with the step index, the learner's metrics and the state.
        shrink: with an :class:`OnlineLearner` (and a 1-D batch), finished runs leave the batch: when the runs
            still learning are at most this fraction of the learner's batch, the learner and the policy keep
            only them (:meth:`OnlineLearner.keep_runs_`), so the last runs of an experiment no longer pay for
            the whole batch; the batch keeps two runs at least (the last run learning beside a finished one,
            masked), so that compiled steps never need a graph of their own for a single run. The env keeps
            every run (a finished run's steps are no longer read: zero actions, or its actor's while it stays in
            the batch); ``state.rows`` lists the runs in the learner's batch and ``state.positions(idx)`` where
            runs sit in it (the callbacks index the learner's modules by it).
            The runs that stay learn exactly as in the whole batch (tests/test_training.py). None: never.
        on_shrink: called with the state just before the batch shrinks, while the finished runs' modules
            are still in it (e.g. to test the runs waiting for their frozen test).
        tensor_loop: step on plain tensors instead of TensorDicts: the policy's module on the observation tensor,
            the library's env through :meth:`~torchrl_kdhp.envs.PendulumEnv.step_tensors` (its resets through
            :meth:`~torchrl_kdhp.envs.PendulumEnv.reset_tensors`, once a trial) and the learner through
            :meth:`OnlineLearner.learn_tensors`: the same dynamics, draws and fused step, without TorchRL's
            per-step bookkeeping (0.14 to 0.24 ms a step for one run, 0.3 to 0.6 ms for 100: docs/benchmarks.md),
            so the same numbers bitwise (tests/test_training.py; should compiling fail, the eager fused step's,
            which are the two calls' of TorchRL's path to rounding). It needs the library's env (a
            :class:`~torchrl_kdhp.envs.PendulumEnv` or :class:`~torchrl_kdhp.envs.RealPendulumEnv`, untransformed),
            a ``TensorDictModule`` policy from ``"observation"`` to ``"action"`` (:func:`~torchrl_kdhp.actors.make_actor_policy`'s,
            a fixed controller's), alone or followed by :class:`~torchrl_kdhp.actors.GaussianExploration`, and no
            learner or an :class:`OnlineLearner` with a fused step and the loss's default keys.
            None (default): wherever those hold, else TorchRL's step; False: always TorchRL's step; True: a
            ``ValueError`` saying which does not hold.

    Returns:
        The final :class:`ProtocolState`.
    """
    if len(env.batch_size) != 1:
        raise ValueError(f"env.batch_size must be (R,), got {tuple(env.batch_size)}")
    if max_trials < 1:
        raise ValueError(f"max_trials must be >= 1, got {max_trials}")
    if not 1 <= success_trials <= max_trials:
        raise ValueError(f"success_trials must be an integer in [1, max_trials={max_trials}], got {success_trials}")
    if shrink is not None and not 0 < shrink < 1:
        raise ValueError(f"shrink must be None or a fraction in (0, 1), got {shrink}")
    R, dev = env.batch_size[0], env.device
    if not isinstance(learner, OnlineLearner) or tuple(learner.loss.actor_network.batch_shape) != (R,):
        shrink = None  # a fixed controller, or a learner whose modules do not hold one run per env element
    zeros = lambda dtype: torch.zeros(R, dtype=dtype, device=dev)
    state = ProtocolState(
        trials=zeros(torch.int64),
        steps=zeros(torch.int64),
        trial_length=zeros(torch.int64),
        success=zeros(torch.bool),
        finished=zeros(torch.bool),
        wall_s=zeros(torch.float64),
        diverged_step=torch.full((R,), -1, dtype=torch.int64, device=dev),
        act_s=zeros(torch.float64),
        successes=zeros(torch.int64),
        success_trials=torch.full((R,), -1, dtype=torch.int64, device=dev),
        success_steps=torch.full((R,), -1, dtype=torch.int64, device=dev),
        trial_lengths=[[] for _ in range(R)],
        diverged_parts=[[] for _ in range(R)],
    )
    # a learner other than OnlineLearner: its loss's diverged_parts, if it has one; else nothing is checked
    diverged_parts = getattr(learner, "diverged_parts", None) or getattr(getattr(learner, "loss", None), "diverged_parts", None)
    act = _tensor_policy(policy)
    why_not = _why_not_tensors(env, act, learner) if tensor_loop is not False else "tensor_loop=False"
    if tensor_loop and why_not is not None:
        raise ValueError(f"tensor_loop=True needs the library's env, policy and learner: {why_not}")
    start = time.perf_counter()  # the runs' wall time counts from the first reset, which the steps' constructor makes
    steps = _TensorDictSteps(env, policy, learner) if why_not is not None else _TensorSteps(env, act, learner)
    t = 0
    while not bool(state.finished.all()):
        if max_total_steps is not None and t >= max_total_steps:
            break
        active = ~state.finished
        rows = state.rows
        batch = R if rows is None else len(rows)
        if shrink is not None and int(active.sum()) <= shrink * batch:
            learning = active if rows is None else active[rows]
            keep = learning.nonzero().flatten()
            if len(keep) == 1 and batch > 1:  # a finished run stays beside the last one: no graph for one run
                keep = torch.cat([keep, (~learning).nonzero().flatten()[:1]]).sort().values
            if len(keep) < batch:
                if on_shrink is not None:
                    on_shrink(state)
                learner.keep_runs_(keep, also=(policy,))
                rows = state.rows = keep if rows is None else rows[keep]
        acting = time.perf_counter()
        with torch.no_grad():
            steps.act(rows)
        state.act_s += active * (time.perf_counter() - acting)
        metrics, terminated, truncated = steps.advance(active, rows)
        state.steps += active
        state.trial_length += active
        if diverged_parts is not None:  # a run whose learned tensors diverged stops here, unsuccessful
            parts = diverged_parts()
            if rows is not None:  # the learner's runs are `rows`: the others have not diverged (they have left)
                parts = {name: _scatter(bad, rows, R) for name, bad in parts.items()}
            diverged = active & any_part(parts, (R,)).to(dev)
            if bool(diverged.any()):
                for i in diverged.nonzero().flatten().tolist():
                    state.diverged_parts[i] = [name for name, bad in parts.items() if bool(bad[i])]
                state.diverged_step[diverged] = state.steps[diverged]
                state.finished |= diverged
                state.wall_s[diverged] = time.perf_counter() - start
                active = active & ~diverged
                if on_finished is not None:
                    on_finished(diverged.nonzero().flatten(), state)
        ended = (terminated | truncated) & active
        if bool(ended.any()):
            for i in ended.nonzero().flatten().tolist():
                state.trial_lengths[i].append(int(state.trial_length[i]))
            state.trials += ended
            state.trial_length[ended] = 0
            won = truncated & active
            first = won & ~state.success
            state.success_trials[first] = state.trials[first]
            state.success_steps[first] = state.steps[first]
            state.successes += won
            state.success |= won
            newly = (won & (state.successes >= success_trials)) | (ended & (state.trials >= max_trials))
            if bool(newly.any()):
                state.finished |= newly
                state.wall_s[newly] = time.perf_counter() - start
                if on_finished is not None:
                    on_finished(newly.nonzero().flatten(), state)
        if on_step is not None:
            on_step(t, metrics, state)
        t += 1
    left = ~state.finished
    if bool(left.any()):  # stopped by max_total_steps: these runs end unsuccessful
        state.finished |= left
        state.wall_s[left] = time.perf_counter() - start
        if on_finished is not None:
            on_finished(left.nonzero().flatten(), state)
    return state


class _TensorDictSteps:
    """The protocol's step through TorchRL: the policy on the step's TensorDict, ``env.step_and_maybe_reset``, the
    learner's ``learn`` on the transition's TensorDict (the learning runs' in ``"learn_mask"``)."""

    def __init__(self, env: PendulumEnv, policy: TensorDictModuleBase, learner) -> None:
        self.env, self.policy, self.learner = env, policy, learner
        self.td = env.reset()

    def act(self, rows: torch.Tensor | None) -> None:
        self.td = self.policy(self.td) if rows is None else _act_on(self.policy, self.td, rows)

    def advance(self, active: torch.Tensor, rows: torch.Tensor | None) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """Step every run (resetting those done), learn; returns the metrics, ``terminated`` and ``truncated``."""
        td = self.td.set("learn_mask", active)
        td, self.td = self.env.step_and_maybe_reset(td)
        metrics = {} if self.learner is None else self.learner.learn(td if rows is None else td[rows])
        R = self.env.batch_size[0]
        return metrics, td.get(("next", "terminated")).reshape(R), td.get(("next", "truncated")).reshape(R)


class _TensorSteps:
    """The same step on plain tensors (``run_protocol``'s ``tensor_loop``): the policy's module on the observation,
    :meth:`~torchrl_kdhp.envs.PendulumEnv.step_tensors` and, for the runs done, ``reset_tensors`` (the draws of
    ``step_and_maybe_reset``, in the same order), then :meth:`OnlineLearner.learn_tensors`."""

    def __init__(self, env: PendulumEnv, act: Callable[[torch.Tensor], torch.Tensor], learner: OnlineLearner | None) -> None:
        self.env, self.module, self.learner = env, act, learner
        self.terminal = learner is not None and not learner.loss.bootstrap_terminal  # loss.terminal's test
        self.obs = env.reset()["observation"]
        self.u = None

    def act(self, rows: torch.Tensor | None) -> None:
        if rows is None:
            self.u = self.module(self.obs)
        else:  # the runs left in the policy's batch; zeros for the others (finished: their steps are not read)
            self.u = _scatter(self.module(self.obs[rows]), rows, self.env.batch_size[0])

    def advance(self, active: torch.Tensor, rows: torch.Tensor | None) -> tuple[dict, torch.Tensor, torch.Tensor]:
        x, u = self.obs, self.u
        x_next, _, terminated, truncated = self.env.step_tensors(u)
        done = terminated | truncated
        self.obs = self.env.reset_tensors(done) if bool(done.any()) else x_next
        if self.learner is None:
            return {}, terminated, truncated
        terminal = terminated if self.terminal else None
        if rows is not None:
            x, u, x_next, active, done = x[rows], u[rows], x_next[rows], active[rows], done[rows]
            terminal = None if terminal is None else terminal[rows]
        metrics = self.learner.learn_tensors(x, u, x_next, mask=active, done=done, terminal=terminal)
        return metrics, terminated, truncated


def _tensor_policy(policy) -> Callable[[torch.Tensor], torch.Tensor] | str:
    """``policy`` as a function of the observation tensor, or why it is not one: a ``TensorDictModule`` from
    ``"observation"`` to ``"action"`` with TensorDictModule's own ``forward`` (its module is then the function:
    :func:`~torchrl_kdhp.actors.make_actor_policy`'s, a fixed controller's), alone or followed by
    :class:`~torchrl_kdhp.actors.GaussianExploration` on ``"action"`` (:func:`~torchrl_kdhp.actors.exploring_policy`)."""
    parts = list(policy.module) if type(policy) is TensorDictSequential else [policy]
    first, noise = parts[0], parts[1:]
    if not (isinstance(first, TensorDictModule) and type(first).forward is TensorDictModule.forward
            and list(first.in_keys) == ["observation"] and list(first.out_keys) == ["action"]):  # fmt: skip
        return f"the policy is a {type(policy).__name__}, not a TensorDictModule from 'observation' to 'action'"
    if not all(type(n) is GaussianExploration and list(n.in_keys) == ["action"] for n in noise):
        return "the policy's modules after its first are not GaussianExploration on 'action'"
    module = first.module
    if not noise:
        return module
    return lambda x: functools.reduce(lambda u, n: n.perturb(u), noise, module(x))


def _why_not_tensors(env, act, learner) -> str | None:
    """Why ``run_protocol`` cannot step on plain tensors (``tensor_loop``) with the policy's function ``act`` (or
    why the policy is none, a string), or None if it can."""
    if type(env) not in (PendulumEnv, RealPendulumEnv):
        return f"the env is a {type(env).__name__}, not the library's PendulumEnv or RealPendulumEnv"
    if isinstance(act, str):
        return act
    if learner is None:
        return None
    if not isinstance(learner, OnlineLearner) or learner.fused_step is None:
        return "the learner is not an OnlineLearner with a fused step (kdhp-train's compile=true; OnlineLearner(fused=True))"
    keys = learner.loss.tensor_keys
    wanted = {"observation": "observation", "action": "action", "mask": "learn_mask", "done": "done", "terminated": "terminated"}
    remapped = {k: getattr(keys, k) for k in wanted if getattr(keys, k) != wanted[k]}
    if remapped:
        return f"the loss reads remapped keys {remapped}"
    return None


def _act_on(policy: TensorDictModuleBase, td: TensorDictBase, rows: torch.Tensor) -> TensorDictBase:
    """``policy`` acting for the runs ``rows`` of ``td`` (the runs left in its batch), its outputs written into
    ``td`` for those runs and zeros for the others (finished runs, whose steps are no longer read)."""
    sub = policy(td[rows])
    for key in policy.out_keys:
        if key in sub.keys(include_nested=True):
            td.set(key, _scatter(sub.get(key), rows, td.batch_size[0]))
    return td


def _scatter(values: torch.Tensor, rows: torch.Tensor, runs: int) -> torch.Tensor:
    """``values`` of the runs ``rows`` as a ``(runs, ...)`` tensor, zero (False) for the other runs."""
    full = values.new_zeros((runs, *values.shape[1:]))
    full[rows.to(values.device)] = values
    return full
