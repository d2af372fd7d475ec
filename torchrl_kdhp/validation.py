"""Checks of arguments and config values: one rule per kind of value, each error naming the value and what is allowed.

A :class:`Rule` says what a value must be (``allowed``, the words of the error) in two parts: its type
(a value of another type raises ``TypeError``) and its range (``ValueError``). Library code checks its
arguments with :func:`check`; config schemas (dataclasses, see :func:`setting`) carry a rule per field,
and :func:`check_config` walks a config against its schema: unknown keys, missing keys, types and ranges,
every error naming the full key (``config key algo.critic.p0 must be a number > 0, got -1``).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf


@dataclass(frozen=True)
class Rule:
    """What a value must be: ``is_type(v)`` (else ``TypeError``) and ``in_range(v)`` (else ``ValueError``)."""

    allowed: str
    is_type: Callable[[Any], bool]
    in_range: Callable[[Any], bool] = lambda v: True

    def error(self, name: str, value: Any) -> Exception | None:
        """The error for ``value`` under the name ``name``, or None when it is allowed."""
        if not self.is_type(value):
            return TypeError(f"{name} must be {self.allowed}, got {value!r} ({type(value).__name__})")
        if not self.in_range(value):
            return ValueError(f"{name} must be {self.allowed}, got {value!r}")
        return None

    def __or__(self, other: Rule) -> Rule:
        """A value allowed by either rule."""
        return Rule(
            f"{self.allowed} or {other.allowed}",
            lambda v: self.is_type(v) or other.is_type(v),
            lambda v: (self.is_type(v) and self.in_range(v)) or (other.is_type(v) and other.in_range(v)),
        )


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def integer(low: int | None = None, high: int | None = None) -> Rule:
    """An int (not a bool) in ``[low, high]`` (either end open when None)."""
    words = {(True, True): "an integer", (False, True): f"an integer >= {low}", (True, False): f"an integer <= {high}"}
    allowed = words.get((low is None, high is None), f"an integer in [{low}, {high}]")
    return Rule(allowed, _is_int, lambda v: (low is None or v >= low) and (high is None or v <= high))


def number(low: float | None = None, high: float | None = None, *, low_open: bool = False, high_open: bool = False) -> Rule:
    """A finite int or float in the interval from ``low`` to ``high``, each end closed unless ``*_open``."""
    if low is None and high is None:
        allowed = "a finite number"
    elif high is None:
        allowed = f"a number {'>' if low_open else '>='} {low:g}"
    elif low is None:
        allowed = f"a number {'<' if high_open else '<='} {high:g}"
    else:
        allowed = f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"

    def in_range(v) -> bool:
        if not math.isfinite(v):
            return False
        above = low is None or (v > low if low_open else v >= low)
        below = high is None or (v < high if high_open else v <= high)
        return above and below

    return Rule(allowed, _is_real, in_range)


def one_of(options: Iterable) -> Rule:
    """One of ``options`` (their type decides the ``TypeError``: a wrong string is a ``ValueError``)."""
    options = list(options)
    types = tuple({type(o) for o in options})
    return Rule(f"one of {options}", lambda v: isinstance(v, types), lambda v: v in options)


def sequence(item: Rule, length: int | None = None) -> Rule:
    """A list or tuple of ``length`` items (any length when None), each allowed by ``item``."""
    count = "a list of" if length is None else f"a list of {length}"
    plural = item.allowed.removeprefix("a ").removeprefix("an ").replace("number", "numbers", 1).replace("integer", "integers", 1)
    return Rule(
        f"{count} {plural}",
        lambda v: isinstance(v, (list, tuple, ListConfig)),
        lambda v: (length is None or len(v) == length) and all(item.error("", x) is None for x in v),
    )


POSITIVE_INT = integer(1)
NON_NEGATIVE_INT = integer(0)
POSITIVE = number(0, low_open=True)
NON_NEGATIVE = number(0)
REAL = number()
BOOL = Rule("true or false", lambda v: isinstance(v, bool))
# a width or range that the computation squares or doubles (a Gaussian's 2 sigma^2, a uniform draw's 2 r): both
# must stay finite in float64, which 1e150 leaves far from overflow
SCALE = number(0, 1e150, low_open=True)
NULL = Rule("null", lambda v: v is None)
ANY = Rule("anything", lambda v: True)


def check(name: str, value: Any, rule: Rule) -> Any:
    """Return ``value`` if ``rule`` allows it; raise the rule's ``TypeError`` or ``ValueError`` naming ``name``."""
    error = rule.error(name, value)
    if error is not None:
        raise error
    return value


def positive(name: str, value: Any) -> float:
    """``float(value)`` if it is a finite number > 0; else the ``TypeError`` / ``ValueError`` naming ``name``."""
    return float(check(name, value, POSITIVE))


def positive_int(name: str, value: Any) -> int:
    """``value`` if it is an int >= 1 (not a bool); else the ``TypeError`` / ``ValueError`` naming ``name``."""
    return check(name, value, POSITIVE_INT)


def batch_shape_of(name: str, value: Any) -> Any:
    """``torch.Size(value)`` if it is a sequence of ints >= 0 (a run's batch dims); else the error naming ``name``."""
    check(name, value, Rule("a sequence of integers >= 0", lambda v: isinstance(v, (tuple, list, torch.Size)),
                            lambda v: all(_is_int(d) and d >= 0 for d in v)))  # fmt: skip
    return torch.Size(value)


def setting(default: Any = MISSING, rule: Rule = ANY) -> Any:
    """A config schema's field with its rule beside it (``default`` is what the schema's instance holds; a
    field with a default may be absent from a config)."""
    return dataclasses.field(default=default, metadata={"rule": rule, "required": default is MISSING})


def check_config(schema: type, node: Mapping | DictConfig | None, prefix: str, *, label: str | None = None) -> None:
    """Check ``node`` against the dataclass ``schema``: every field present and allowed by its rule, no other key.

    Fields whose type is itself a dataclass are checked recursively; every error names the full key
    ``prefix + field`` (``prefix`` ends with a dot, e.g. ``"algo."``). ``label`` names the schema in the
    unknown-key error (default: the schema's name).
    """
    if not isinstance(node, (Mapping, DictConfig)):
        raise TypeError(f"config key {prefix.rstrip('.')} must be a mapping of {label or schema.__name__}'s settings, got {node!r}")
    fields = {f.name: f for f in dataclasses.fields(schema)}
    unknown = sorted(set(node.keys()) - set(fields))
    if unknown:
        raise ValueError(
            f"config key {prefix}{unknown[0]} is not a setting of {label or schema.__name__}; its settings are {sorted(fields)}"
        )
    for name, f in fields.items():
        key = prefix + name
        if name not in node:
            if not f.metadata.get("required", True):
                continue
            raise ValueError(f"config key {key} is missing; it must be {f.metadata.get('rule', ANY).allowed}")
        value = node[name]
        if isinstance(value, (DictConfig, ListConfig)):
            value_plain = OmegaConf.to_container(value, resolve=True)
        else:
            value_plain = value
        inner = _dataclass_type(f)
        if inner is not None and isinstance(value_plain, Mapping):
            check_config(inner, value, key + ".")
            continue
        check(f"config key {key}", value_plain, f.metadata.get("rule", ANY))


def _dataclass_type(f: dataclasses.Field) -> type | None:
    kind = f.type if isinstance(f.type, type) else f.metadata.get("schema")
    return kind if isinstance(kind, type) and dataclasses.is_dataclass(kind) else None


def nested(schema: type, rule: Rule | None = None, *, required: bool = True) -> Any:
    """A field holding another schema's block (checked by :func:`check_config`); ``rule`` allows other
    values too (e.g. ``NULL`` for an optional block); ``required=False``: the block may be absent."""
    allowed = Rule(f"a mapping of {schema.__name__}'s settings", lambda v: isinstance(v, Mapping))
    return dataclasses.field(default_factory=schema, metadata={"schema": schema, "required": required,
                                                               "rule": allowed if rule is None else allowed | rule})
