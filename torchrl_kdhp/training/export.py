"""The online learner's step as a ``torch.export`` program that a process with torch alone loads and runs.

    from torchrl_kdhp.training.export import export_learner_step
    export_learner_step(agent.learner, "learner.pt2")

Then, without this package::

    step = torch.export.load("learner.pt2").module()
    u_next = step(x, u, x_next, mask, done)   # learns on (x, u, x_next), returns the next action

The program holds the learner's whole state (the actor's weights, the critic's weights, dictionary, inverse
Gram matrix, RLS matrix and traces) as buffers and updates them in place on each call: the critic's step and
the actor's gradient of the loss's ``fused_step`` (the step ``compile=true`` runs), the actor's gradient bound
if the learner has one, then plain SGD at the optimizer's rates; it returns the updated actor's action at
``x_next`` (``MLPActor.act``: the next control, before any exploration noise). ``step.state_dict()`` reads
the state: buffer ``state_i`` is the learner's tensor named ``load_state_names(path)[i]``
(``loss.actor_network.net.W1``, ...).

Why not ``torch.export`` of the step directly: torch 2.13's export (strict or not) fails inside
``torch.func.vjp``, which the plant's Jacobians and the actor's pullback use. ``make_fx`` traces through
``torch.func`` to plain ATen operations first; that graph exports.

Speed: the loaded program runs its ATen operations one by one, as the eager fused step does, and takes about
as long (docs/benchmarks.md). :func:`compile_learner_step` compiles the same graph ahead of time with
AOTInductor, as a function of the state (in torch 2.13 an AOTInductor package of the stateful program does not
carry its buffers' updates from one call to the next: its actions left the learner's within 50 steps).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from torch.fx.experimental.proxy_tensor import make_fx

from torchrl_kdhp.critics import blocks
from torchrl_kdhp.training.protocol import OnlineLearner, plain_sgd_problem

__all__ = ["compile_learner_step", "export_learner_step", "load_state_names"]


class _Step(torch.nn.Module):
    """The learner's fused step (the loss's ``fused_step``, K^-1 updated in it, then the actor-step bound) as a
    module's forward, for ``torch.func.functional_call`` (the loss's tensors under ``loss.``)."""

    def __init__(self, learner: OnlineLearner, width: int) -> None:
        super().__init__()
        self.loss, self.width = learner.loss, width
        object.__setattr__(self, "learner", learner)  # not a submodule: its loss is this module's

    def forward(self, x, u, x_next, mask, done):
        return self.learner._fused_step_bounded(x, u, x_next, mask, self.width, done, None, defer=False)


class _Act(torch.nn.Module):
    """The actor's ``act`` as a module's forward (its parameters under ``actor_network.``)."""

    def __init__(self, actor: torch.nn.Module) -> None:
        super().__init__()
        self.actor_network = actor

    def forward(self, x):
        return self.actor_network.act(x)


class _ExportedLearner(torch.nn.Module):
    """The traced step ``graph`` with the learner's state as this module's buffers, updated in place."""

    def __init__(self, graph: torch.fx.GraphModule, state: dict[str, torch.Tensor]) -> None:
        super().__init__()
        object.__setattr__(self, "graph", graph)  # not a submodule: its constants are the program's own
        self.size = len(state)  # the names are saved beside the program (load_state_names)
        for i, t in enumerate(state.values()):
            self.register_buffer(f"state_{i}", t.detach().clone())

    def forward(self, x, u, x_next, mask, done):
        state = [getattr(self, f"state_{i}") for i in range(self.size)]
        *new, u_next = self.graph(*state, x, u, x_next, mask, done)
        for t, value in zip(state, new):
            t.copy_(value)
        return u_next


def _rates(learner: OnlineLearner) -> dict[int, float]:
    """Each optimized parameter's SGD rate, by ``id``; a ValueError unless the optimizer is plain SGD."""
    opt = learner.optimizer
    if getattr(learner, "scheduler", None) is not None:
        raise ValueError(f"export_learner_step exports constant SGD rates, got a learner whose actor's rate changes each "
                         f"step (actor_lr_warmup={learner.actor_lr_warmup})")
    problem = plain_sgd_problem(opt)
    if problem is not None:
        raise ValueError(f"export_learner_step exports plain SGD steps (no momentum, weight decay, dampening, nesterov, "
                         f"maximize or tensor rate), got {problem}")
    return {id(p): float(group["lr"]) for group in opt.param_groups for p in group["params"]}


def _trace(learner: OnlineLearner) -> tuple[torch.fx.GraphModule, dict[str, torch.Tensor], tuple[torch.Tensor, ...]]:
    """``learner``'s step as a graph of ATen operations, ``graph(*state, x, u, x_next, mask, done) -> (*new
    state, u_next)``; its state (name -> tensor, in the graph's order) and example inputs."""
    loss = learner.loss
    if getattr(loss, "fused_step", None) is None:
        raise TypeError(f"exporting a learner step needs a loss with a fused_step (KDHPLoss, DHPLoss), got {type(loss).__name__}")
    if learner.model is not None:
        raise ValueError("exporting a learner step needs a fixed model; a learned model's update is not in the fused step")
    rates = _rates(learner)
    step = _Step(learner, loss.fused_width(full=True))
    params = dict(step.named_parameters())
    state = params | dict(step.named_buffers())
    names = list(state)
    actor = loss.actor_network
    act = _Act(actor)

    def traced(*flat):
        values = {n: t.clone() for n, t in zip(names, flat)}  # the step updates them in place
        x, u, x_next, mask, done = flat[len(names):]
        grads, _ = torch.func.functional_call(step, values, (x, u, x_next, mask, done))
        grads = {f"loss.{k}": g for k, g in grads.items()}  # the actor's already bounded (_fused_step_bounded)
        for n, p in params.items():
            if n in grads and id(p) in rates:
                values[n] = values[n] - rates[id(p)] * grads[n]
        acting = {k.removeprefix("loss."): v for k, v in values.items() if k.startswith("loss.actor_network.")}
        u_next = torch.func.functional_call(act, acting, (x_next,))
        return (*[values[n] for n in names], u_next)

    B, plant = tuple(actor.batch_shape), loss.plant
    ref = next(iter(state.values()))
    x = torch.zeros(*B, plant.state_dim, dtype=ref.dtype, device=ref.device)
    example = (x, torch.zeros(*B, plant.action_dim, dtype=ref.dtype, device=ref.device), x.clone(),
               torch.ones(B, dtype=torch.bool, device=ref.device), torch.zeros(B, dtype=torch.bool, device=ref.device))
    state = {n: t.detach().clone() for n, t in state.items()}
    with torch.no_grad(), blocks.disabled():  # the dense critic code: a process without this package runs the program
        graph = make_fx(traced)(*state.values(), *example)
    return graph, state, example


def _output(path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def export_learner_step(learner: OnlineLearner, path: str | Path) -> Path:
    """Save ``learner``'s step (its loss's ``fused_step``, then SGD) with its current state as a
    ``torch.export`` program (the module docstring says how to run it). The runs are the learner's batch
    (``B``, the actor's batch shape): the program takes ``x (*B, n)``, ``u (*B, m)`` (the applied action),
    ``x_next (*B, n)``, ``mask`` and ``done`` (bool ``(*B,)``: the runs that learn, the trajectories that end
    here) and returns ``(*B, m)``. A kernel critic works on its whole capacity (its unfilled slots are inert:
    the same numbers as the learner's filled block, to rounding), so one program serves any dictionary size.

    Raises:
        TypeError: the loss has no ``fused_step`` (KDHP's and DHP's have).
        ValueError: a learned model (its update is not part of the fused step), an optimizer other than
            plain SGD, or a rate that changes each step (``actor_lr_warmup``).
    """
    graph, state, example = _trace(learner)
    program = torch.export.export(_ExportedLearner(graph, state), example, strict=False)
    path = _output(path)
    torch.export.save(program, path, extra_files={"state_names.json": json.dumps(list(state))})
    return path


def compile_learner_step(learner: OnlineLearner, path: str | Path) -> tuple[Path, Path]:
    """The same step compiled ahead of time by AOTInductor: a package at ``path`` and the learner's current
    state beside it (``<path stem>.state.pt``). The package is a function, not a module: the caller keeps
    the state and passes it in::

        step = torch._inductor.aoti_load_package("learner.pt2")
        saved = torch.load("learner.state.pt")          # {"names": [...], "state": [tensors]}
        state = saved["state"]
        *state, u_next = step(*state, x, u, x_next, mask, done)

    The generated code runs the step without Python between its operations (docs/benchmarks.md: a fraction
    of ``compile=true``'s step). Compiling takes about a minute. Raises as :func:`export_learner_step`.
    """
    graph, state, example = _trace(learner)
    program = torch.export.export(graph, (*state.values(), *example), strict=False)
    path = _output(path)
    torch._inductor.aoti_compile_and_package(program, package_path=str(path))
    state_path = path.with_name(f"{path.stem}.state.pt")
    torch.save({"names": list(state), "state": list(state.values())}, state_path)
    return path, state_path


def load_state_names(path: str | Path) -> list[str]:
    """The learner's names of an exported step's buffers ``state_0``, ``state_1``, ... (saved beside the
    program, so that a process with torch alone reads them too: ``torch.export.load(path, extra_files=
    {"state_names.json": ""})``)."""
    files = {"state_names.json": ""}
    torch.export.load(path, extra_files=files)
    return json.loads(files["state_names.json"])
