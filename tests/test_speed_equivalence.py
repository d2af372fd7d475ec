"""The speed work of issue 8 changes no result: a short learning run matches the reference implementation.

``data/speed_reference.json`` was recorded by the implementation before the optimizations (commit 948a174:
plant Jacobians by ``vmap(jacrev)``, the cost gradient by a separate ``autograd.grad``, three actor forward
passes per step) for 300 protocol steps of KDHP and DHP, default config, R = 3 runs (seeds 0, 1, 2),
float64: every actor (and DHP critic) parameter, the kernel critic's fill, alpha and diag(P), the trial
lengths and the env state. The optimized code must reproduce them within 1e-10.
"""
from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_module

from torchrl_kdhp import make_plant
from torchrl_kdhp._compile import compile_step
from torchrl_kdhp.training.agents import build_agent, build_env
from torchrl_kdhp.training.protocol import OnlineLearner, run_protocol

REFERENCE = json.loads((Path(__file__).parent / "data" / "speed_reference.json").read_text())
F64 = torch.float64


def fingerprint(algo: str, *overrides: str, fused: bool = False, steps: int = 300) -> dict:
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=[f"algo={algo}", "progress=false", *overrides])
    seeds = [0, 1, 2]
    env = build_env(cfg, seeds)
    agent = build_agent(cfg, env, seeds)
    if fused:  # the one-function step of compile=true, run eagerly
        agent.learner = OnlineLearner(agent.learner.loss, agent.learner.optimizer, fused=True)
    state = run_protocol(env, agent.policy, agent.learner, max_total_steps=steps)
    rec = {
        "actor": [p.detach().flatten().tolist() for p in agent.actor.parameters()],
        "trial_lengths": state.trial_lengths,
        "env_state": env._state.flatten().tolist(),
    }
    c = agent.critic
    if algo == "kdhp":
        rec["critic"] = {"count": c.count.tolist(), "alpha": c.alpha.flatten().tolist(),
                         "P_diag": c.P.diagonal(dim1=-2, dim2=-1).flatten().tolist()}
    else:
        rec["critic"] = {"params": [p.detach().flatten().tolist() for p in c.parameters()]}
    return rec


def assert_matches_reference(ours: dict, algo: str, ref: dict | None = None, rtol: float = 0.0) -> None:
    ref = REFERENCE[algo] if ref is None else ref
    assert ours["trial_lengths"] == ref["trial_lengths"]
    for key in ("actor", "env_state"):
        for a, b in zip(ours[key], ref[key], strict=True):
            torch.testing.assert_close(torch.tensor(a, dtype=F64), torch.tensor(b, dtype=F64), rtol=rtol, atol=1e-10)
    for key, value in ref["critic"].items():
        if key == "count":
            assert ours["critic"][key] == value
        elif key == "params":
            for a, b in zip(ours["critic"][key], value, strict=True):
                torch.testing.assert_close(torch.tensor(a, dtype=F64), torch.tensor(b, dtype=F64), rtol=rtol, atol=1e-10)
        else:
            torch.testing.assert_close(torch.tensor(ours["critic"][key], dtype=F64), torch.tensor(value, dtype=F64),
                                       rtol=rtol, atol=1e-10)


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_short_learning_run_matches_the_reference_implementation(algo):
    assert_matches_reference(fingerprint(algo), algo)


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_fused_step_matches_the_reference_implementation(algo):
    # fused_step: torch.func vjp for du/dx and the gradients; KDHP's critic on width fill + 1
    assert_matches_reference(fingerprint(algo, fused=True), algo)


def test_compiled_learning_matches_the_reference_implementation():
    # compile=true: the fused step, the acting policy and the env's dynamics through torch.compile
    assert_matches_reference(fingerprint("kdhp", "compile=true"), "kdhp")


def test_compiled_dhp_matches_eager_dhp():
    # DHP's gradient-trained critic amplifies rounding differences (generated code rounds differently from
    # eager's kernels, ~1e-17 at the first step) by about 10% a step: 3e-13 after 90 steps, 1e-3 after 300
    # (measured); so the comparison with the eager run is over 100 steps, relative to the values (a DHP run
    # whose cart runs away reaches ~1e6 m in that time)
    eager = fingerprint("dhp", steps=100)
    assert_matches_reference(fingerprint("dhp", "compile=true", steps=100), "dhp", ref=eager, rtol=1e-7)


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
            learner = OnlineLearner(agent.learner.loss, agent.learner.optimizer, fused=True)

            def broken(*args):
                raise torch._dynamo.exc.BackendCompilerFailed("inductor", RuntimeError("no compiler here"), None)

            learner._fused = broken
            agent.learner = learner
        with pytest.warns(UserWarning, match="falling back to eager") if broken_compiler else contextlib.nullcontext():
            run_protocol(env, agent.policy, agent.learner, max_total_steps=20)
        if broken_compiler:
            assert agent.learner._fused is None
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
