"""``torch.compile`` for the per-step functions of a built learner: fewer guards, a clean fallback."""
from __future__ import annotations

import inspect
import types
import warnings
from collections.abc import Callable, Collection, Iterable

import torch

__all__ = ["compile_step", "call_compiled", "declared_sizes", "mark_sizes"]

_KEPT_GUARDS = ("TENSOR_MATCH", "SHAPE_ENV", "GRAD_MODE", "GLOBAL_STATE", "DUPLICATE_INPUT", "NO_TENSOR_ALIASING")


def _step_guards(entries) -> list[bool]:
    """The guards a compiled step keeps: on its tensors (shapes, dtypes, strides, aliasing), the symbolic
    sizes, grad mode and a ``width`` argument; not the ~500 on module attributes and globals (0.2 to 0.4 ms
    per call on the 2-core CPU), which a built learner, policy or env does not change."""
    return [e.guard_type in _KEPT_GUARDS or e.name in ("width", "L['width']") for e in entries]


def compile_step(fn: Callable) -> Callable:
    """``torch.compile(fn)`` keeping only the guards of :func:`_step_guards`, without Inductor's per-call input
    asserts (``_NO_ASSERTS``), with a cache of its own.

    The compiled function does not re-check the attributes of the modules it reads (a rate, a capacity, a
    bound) on each call, so build a new one after changing them. Dynamo keeps its compiled graphs, and
    counts recompilations against ``recompile_limit``, per code object: ``fn`` (a function or a bound
    method) is compiled through a copy of its code object, so learners built in one process (a table's
    rows, a benchmark's sizes) never share graphs, whose constants would be another learner's, nor the limit.
    """
    func, owner = (fn.__func__, fn.__self__) if inspect.ismethod(fn) else (fn, None)
    own = types.FunctionType(func.__code__.replace(), func.__globals__, func.__name__, func.__defaults__, func.__closure__)
    own.__kwdefaults__ = func.__kwdefaults__
    own = own if owner is None else types.MethodType(own, owner)
    return torch.compile(own, options={"guard_filter_fn": _step_guards, **_NO_ASSERTS})


# Inductor's checks of each input's sizes and strides (and of its alignment and scalars) at every call, in the
# generated Python around the kernels: the guards kept (TENSOR_MATCH) check the same before the graph is chosen.
# Without them a real-time learning step (one run, d = 100) took 5% less (0.95x, eight alternations in one process)
_NO_ASSERTS = {"size_asserts": False, "alignment_asserts": False, "scalar_asserts": False}


# Parameters and buffers as dynamic as the other inputs: a step first compiled for one batch of runs compiles
# once more, with the batch a symbolic size, when runs leave the batch (twice: dynamo gives size 1 a graph of
# its own), instead of once per batch size; so too when a buffer grows (a kernel critic's K^-1 and P); with
# ``call_compiled``'s ``sizes`` those sizes are symbolic from the first call. Set around a call whose batch or
# ``key`` differs from the last call's (the calls that compile for new sizes), not for the process: dynamo's
# config costs about 20 us to set.
_DYNAMIC_PARAMETERS = {"force_parameter_static_shapes": False, "force_nn_module_property_static_shapes": False}


def mark_sizes(pairs: Iterable[tuple[torch.Tensor, Collection[int]]]) -> None:
    """Mark every dim of each tensor static but the dims named beside it (``(tensor, dims)`` pairs; a negative
    dim counts from the end): a call that compiles with ``assume_static_by_default=False`` (:func:`call_compiled`'s
    ``sizes``) takes exactly the named dims as symbolic. Marks are the tensor object's own: a view or a
    detached alias of it is unmarked."""
    for t, varying in pairs:
        keep = {d % t.ndim for d in varying} if t.ndim else set()
        for d in range(t.ndim):
            if d not in keep:
                torch._dynamo.mark_static(t, d)


def declared_sizes(modules: Iterable[torch.nn.Module], args: tuple, runs: tuple[int, ...]) -> list[tuple[torch.Tensor, tuple[int, ...]]]:
    """``(tensor, dims)`` for :func:`call_compiled`'s ``sizes``: the dims ``runs`` of each tensor argument in
    ``args``; of each parameter and buffer of ``modules`` the dims its module declares with a ``varying_sizes()``
    method (the runs of a batched net, a kernel critic's allocation), none for the others (a plant's constants)."""
    declared = {}
    for m in (sub for module in modules for sub in module.modules()):
        own = getattr(m, "varying_sizes", None)
        if callable(own):
            declared.update((id(t), (t, tuple(dims))) for t, dims in own())
    pairs = [(a, runs) for a in args if torch.is_tensor(a)]
    for module in modules:
        pairs += [declared.get(id(t), (t, ())) for t in (*module.parameters(), *module.buffers())]
    return pairs


def call_compiled(
    owner: object, attr: str, eager: Callable, *args, key: object = None,
    sizes: Callable[[tuple], Iterable[tuple[torch.Tensor, Collection[int]]]] | None = None,
):
    """``getattr(owner, attr)(*args)``, or ``eager(*args)`` when that is None; if compiling fails (e.g. no
    C++ compiler) warn once, set the attribute to None and run ``eager``. ``key``: what else sizes the
    compiled graph's tensors (the sizes of buffers it reads), beside the batch of ``args[0]``.

    ``sizes(args)``: the ``(tensor, dims)`` of every tensor the function reads (its arguments, the modules'
    parameters and buffers) with the dims that vary between calls (the runs, a buffer that grows). Given, the
    first call compiles with exactly those dims symbolic, and every int argument (a width), so that later
    batch sizes, growths and widths reuse its graph (:func:`mark_sizes`, ``assume_static_by_default=False``);
    without it, the first call specializes every size and a change compiles once more with the changed
    sizes symbolic (dynamo's automatic dynamic shapes). With ``sizes`` the tensor arguments are passed as
    detached aliases on the calls that mark them (the caller's tensors stay unmarked, so other compiled
    functions reading them keep their graphs): for steps that need no gradient through their arguments."""
    compiled = getattr(owner, attr)
    if compiled is not None:
        try:
            batch = (args[0].shape[:1] if args and torch.is_tensor(args[0]) else None, key)
            seen = f"{attr}_batch"  # per compiled attribute: an owner may hold several
            if batch == getattr(owner, seen, None):
                return compiled(*args)
            config = dict(_DYNAMIC_PARAMETERS)
            if sizes is not None:
                args = tuple(a.detach() if torch.is_tensor(a) else a for a in args)
                mark_sizes(sizes(args))  # the tensors as they are now (a growth or a smaller batch made new ones)
                config["assume_static_by_default"] = False
            with torch._dynamo.config.patch(config):
                out = compiled(*args)
            setattr(owner, seen, batch)
            return out
        except torch._dynamo.exc.BackendCompilerFailed as err:
            warnings.warn(f"compiled {attr.strip('_')} failed, falling back to eager: {err}", stacklevel=3)
            setattr(owner, attr, None)
    return eager(*args)
