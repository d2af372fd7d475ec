"""The speed work changes no result: short learning runs match the implementation from before it.

What this protects against: the optimized learning step (plant Jacobians by a replicated reverse pass, the
fused ``torch.func.vjp`` step, ``torch.compile``) computing something other than the straightforward step it
replaced. ``speed_reference.py`` (beside this file) says what a fingerprint holds and how
``data/speed_reference.json`` was recorded and is regenerated.

What "match" means: each quantity of each run within ``RTOL`` of the reference, relative to the largest
magnitude of that quantity in that run (each parameter tensor, the env state, alpha, diag(P)), and the same
trial lengths. Last bits differ between CPUs and BLAS kernels (AVX2 and AVX-512 reduce in other orders) and
between the optimized and the straightforward arithmetic; over the 300 recorded steps of these non-chaotic runs
they grow to about 3e-14 of a run's scale (measured: the reference of an AVX-512 machine against an AVX2
one), far below ``RTOL``; a wrong formula (D for D^T, a sign in eq. 19) moves them by more than 1e-3.
"""
from __future__ import annotations

import contextlib
import json

import pytest
import torch
from hydra import compose, initialize_config_module
from torch._dynamo.utils import counters
from speed_reference import PATH, SEEDS, STEPS, fingerprint

from torchrl_kdhp import make_plant
from torchrl_kdhp._compile import compile_step
from torchrl_kdhp.algorithms import build_agent
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.protocol import OnlineLearner, run_protocol

REFERENCE = json.loads(PATH.read_text())
F64 = torch.float64
RTOL = 1e-9


def assert_runs_close(ours, ref, what: str, rtol: float = RTOL) -> None:
    """Each run's row of ``ours`` within ``rtol`` of ``ref``'s, relative to that row's largest magnitude."""
    a, b = torch.tensor(ours, dtype=F64), torch.tensor(ref, dtype=F64)
    assert a.shape == b.shape, f"{what}: shape {tuple(a.shape)}, reference {tuple(b.shape)}"
    scale = b.abs().amax(-1, keepdim=True).clamp_min(torch.finfo(F64).tiny)
    err = ((a - b).abs() / scale).amax(-1)
    assert (err <= rtol).all(), f"{what}: per-run relative error {err.tolist()} (allowed {rtol})"


def assert_matches_reference(ours: dict, algo: str, ref: dict | None = None, rtol: float = RTOL) -> None:
    ref = REFERENCE[algo] if ref is None else ref
    assert ours["trial_lengths"] == ref["trial_lengths"]
    assert_runs_close(ours["env_state"], ref["env_state"], "env state", rtol)
    for i, (a, b) in enumerate(zip(ours["actor"], ref["actor"], strict=True)):
        assert_runs_close(a, b, f"actor parameter {i}", rtol)
    for key, value in ref["critic"].items():
        if key == "count":
            assert ours["critic"][key] == value
        elif key == "params":
            for i, (a, b) in enumerate(zip(ours["critic"][key], value, strict=True)):
                assert_runs_close(a, b, f"critic parameter {i}", rtol)
        else:
            assert_runs_close(ours["critic"][key], value, f"critic {key}", rtol)


def test_the_reference_is_of_the_recorded_seeds_and_horizon():
    assert REFERENCE["recorded_by"]["seeds"] == list(SEEDS) and REFERENCE["recorded_by"]["steps"] == STEPS


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_the_reference_runs_are_not_chaotic(algo):
    # the comparisons below are meaningful only if rounding differences stay small over the horizon: a
    # relative perturbation of 1e-12 of the initial actor weights (thousands of times any rounding
    # difference) must stay within RTOL (a chaotic run, e.g. DHP's seed 10, fails this by orders of magnitude)
    assert_matches_reference(fingerprint(algo, perturb=1e-12), algo, ref=fingerprint(algo))


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_short_learning_run_matches_the_reference_implementation(algo):
    assert_matches_reference(fingerprint(algo), algo)


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_fused_step_matches_the_reference_implementation(algo):
    # fused_step: torch.func vjp for du/dx and the gradients; KDHP's critic on width fill + 1
    assert_matches_reference(fingerprint(algo, fused=True), algo)


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_compiled_learning_matches_the_reference_implementation(algo, monkeypatch):
    # compile=true: the fused step, the acting policy and the env's dynamics through torch.compile; its
    # generated code rounds differently from eager kernels (about 1e-17 at the first step), and DHP's
    # gradient-trained critic amplifies that more than KDHP's closed-form one, still far below RTOL here.
    # KDHP: the kernel critic's K^-1 and P start at 8 slots and grow with the dictionaries (19 to 32 elements
    # here: to 16, 24 and 40 slots); the first call compiles the step with the runs, the width and the
    # allocation symbolic, and every growth reuses that graph (as do the acting policy's and the env's)
    seen = []
    if algo == "kdhp":
        monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    ours = fingerprint(algo, "compile=true", on_step=lambda agent: seen.append(
        (getattr(agent.critic, "allocated", None), counters["stats"]["unique_graphs"])))
    assert_matches_reference(ours, algo)
    if algo == "kdhp":
        assert [a for a, _ in seen] == sorted(a for a, _ in seen) and {a for a, _ in seen} == {8, 16, 24, 40}
        assert len({g for _, g in seen}) == 1  # no graph after the first step's


def test_fused_step_equals_the_two_calls_with_every_critic_option():
    # RLS-TD(lambda) with its trace cleared at each trial's end (bounded or not), exact KRLS growth, the odd
    # linear + Gaussian kernel, bounded forgetting: the fused step runs the same critic arithmetic as update_critic;
    # the actor's second step on the dictionary's states the same actor arithmetic as forward; the target expanded
    # through the model (target_horizon) the same model rollout; the sweep over the dictionary (dictionary_sweep) the same
    # sweep (LSTD(lambda) with KRLS growth: its runs here are chaotic within 40 steps, so
    # tests/test_kernel_critic.py compares its tensor-only calls with the checked ones on a stream instead)
    bounded = ("algo.critic.forgetting=0.995", "algo.critic.bounded_forgetting=true")
    for options in [("algo.critic.trace_decay=0.6", *bounded), ("algo.critic.growth=krls", *bounded),
                    ("kernel=linear_gaussian", "algo.critic.odd=true", "algo.critic.trace_decay=0.6",
                     "algo.critic.bounded_trace=true"),
                    # a bound of 1 m/s^2 saturates about 1 action in 13 here: the projected step and D's exact du/dx act
                    ("env.action_bound=1.0", "algo.actor.bound_mode=projected", "algo.actor.jacobian_at_bound=zero",
                     "algo.critic.actor_after=6"),
                    ("algo.critic.actor_on_dictionary=1.0", "algo.actor.bound_mode=projected"),
                    ("algo.critic.target_horizon=4",), ("algo.critic.dictionary_sweep=0.5",)]:
        two_calls = fingerprint("kdhp", *options, steps=200)
        assert_matches_reference(fingerprint("kdhp", *options, fused=True, steps=200), "kdhp", ref=two_calls)
        if "algo.critic.trace_decay=0.6" in options and "algo.critic.odd=true" not in options:
            assert all(len(t) > 1 for t in two_calls["trial_lengths"])  # trials ended: traces were cleared


def reference_derivatives(plant, x, u):
    """The pre-issue-8 path: vmap(jacrev) of the step per sample, autograd of the summed cost."""
    F, G = torch.func.vmap(torch.func.jacrev(plant.step, argnums=(0, 1)))(x, u)
    xg, ug = x.clone().requires_grad_(True), u.clone().requires_grad_(True)
    dcdx, dcdu = torch.autograd.grad(plant.cost(xg, ug).sum(), (xg, ug))
    return F, G, dcdx, dcdu


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_replicated_reverse_pass_equals_vmap_jacrev(name):
    plant = make_plant(name)
    g = torch.Generator().manual_seed(0)
    x = 0.2 * torch.randn(7, plant.state_dim, generator=g, dtype=F64)
    u = 3.0 * torch.randn(7, plant.action_dim, generator=g, dtype=F64)
    with torch.no_grad():  # the critic's step calls it under no_grad
        ours = plant.derivatives(x, u)
    for a, b in zip(ours, reference_derivatives(plant, x, u), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-14)
    F, G = plant.jacobians(x[0], u[0])  # unbatched
    torch.testing.assert_close(F, ours[0][0], rtol=0, atol=0)
    torch.testing.assert_close(G, ours[1][0], rtol=0, atol=0)


def test_compiled_derivatives_fall_back_to_eager_when_compilation_fails():
    plant = make_plant("cartpole")
    x, u = torch.zeros(2, 4, dtype=F64), torch.ones(2, 1, dtype=F64)
    expected = plant.derivatives(x, u)

    def broken(*args):
        raise torch._dynamo.exc.BackendCompilerFailed("inductor", RuntimeError("no compiler here"), None)

    plant._compiled_derivatives = broken
    with pytest.warns(UserWarning, match="falling back to eager"):
        got = plant.derivatives(x, u)
    assert plant._compiled_derivatives is None
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_compiled_derivatives_equal_eager():
    plant = make_plant("cartpole")
    x = 0.1 * torch.randn(3, 4, generator=torch.Generator().manual_seed(1), dtype=F64)
    u = torch.full((3, 1), 2.0, dtype=F64)
    expected = plant.derivatives(x, u)
    got = plant.compile_derivatives().derivatives(x, u)
    assert plant._compiled_derivatives is not None  # compiled, no fallback
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-14)


def test_compiled_learner_falls_back_to_the_two_calls_when_compilation_fails():
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=["algo=kdhp", "progress=false"])
    runs = []
    for broken_compiler in (False, True):
        env = build_env(cfg, [0, 1])
        agent = build_agent(cfg, env, [0, 1])
        if broken_compiler:
            def broken(*args):
                raise torch._dynamo.exc.BackendCompilerFailed("inductor", RuntimeError("no compiler here"), None)

            agent.learner = OnlineLearner(agent.learner.loss, agent.learner.optimizer, compile=True,
                                          compiler=lambda step: broken)  # fmt: skip
        with pytest.warns(UserWarning, match="falling back to eager") if broken_compiler else contextlib.nullcontext():
            run_protocol(env, agent.policy, agent.learner, max_total_steps=20)
        if broken_compiler:
            assert agent.learner.fused_step is None
            assert agent.learner._check is None  # the divergence check fell back too
        runs.append([p.detach().clone() for p in agent.actor.parameters()] + [agent.critic.alpha.clone()])
    for a, b in zip(*runs, strict=True):
        assert torch.equal(a, b)


class _Scaled(torch.nn.Module):
    def __init__(self, a: float) -> None:
        super().__init__()
        self.a = a

    def step(self, x: torch.Tensor) -> torch.Tensor:
        return self.a * x + 1.0


def test_compiled_steps_never_share_graphs_or_the_recompile_limit():
    # compile_step drops the guards on module attributes: two modules of equal shapes must still get their
    # own graphs (their constants differ), and many compiled steps in one process must all compile
    x = torch.arange(3.0, dtype=F64)
    f2, f3 = compile_step(_Scaled(2.0).step), compile_step(_Scaled(3.0).step)
    assert torch.equal(f2(x), 2.0 * x + 1.0) and torch.equal(f3(x), 3.0 * x + 1.0)
    for k in range(10):  # more than dynamo's default recompile_limit (8) of one code object
        assert torch.equal(compile_step(_Scaled(float(k)).step)(x), k * x + 1.0)
