"""``torch.compile`` for the per-step functions of a built learner: fewer guards, a clean fallback."""
from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

__all__ = ["compile_step", "call_compiled"]

_KEPT_GUARDS = ("TENSOR_MATCH", "SHAPE_ENV", "GRAD_MODE", "GLOBAL_STATE", "DUPLICATE_INPUT", "NO_TENSOR_ALIASING")


def _step_guards(entries) -> list[bool]:
    """The guards a compiled step keeps: on its tensors (shapes, dtypes, strides, aliasing), the symbolic
    sizes, grad mode and a ``width`` argument; not the ~500 on module attributes and globals (0.2 to 0.4 ms
    per call on the 2-core CPU), which a built learner, policy or env does not change."""
    return [e.guard_type in _KEPT_GUARDS or e.name in ("width", "L['width']") for e in entries]


def compile_step(fn: Callable) -> Callable:
    """``torch.compile(fn)`` keeping only the guards of :func:`_step_guards`: the compiled function does not
    re-check the attributes of the modules it reads (a rate, a capacity, a bound) on each call, so build
    a new one after changing them."""
    return torch.compile(fn, options={"guard_filter_fn": _step_guards})


def call_compiled(owner: object, attr: str, eager: Callable, *args):
    """``getattr(owner, attr)(*args)``, or ``eager(*args)`` when that is None; if compiling fails (e.g. no
    C++ compiler) warn once, set the attribute to None and run ``eager``."""
    compiled = getattr(owner, attr)
    if compiled is not None:
        try:
            return compiled(*args)
        except torch._dynamo.exc.BackendCompilerFailed as err:
            warnings.warn(f"compiled {attr.strip('_')} failed, falling back to eager: {err}", stacklevel=3)
            setattr(owner, attr, None)
    return eager(*args)
