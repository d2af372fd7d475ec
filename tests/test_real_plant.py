"""The emulated real plant: each imperfection on its own, the nominal limit, seeding, presets, bad values."""
from __future__ import annotations

import math
from dataclasses import replace
from importlib.resources import files

import pytest
import torch
from omegaconf import OmegaConf, open_dict
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs import PRESETS, Imperfections, RealPendulumEnv
from torchrl_kdhp.envs.real import RealCartPole, RealDoubleCartPole

F64 = torch.float64
NAMES = ["cartpole", "double_cartpole"]


def at_rest(env) -> TensorDict:
    """Reset every element to the origin (set_state sets the hidden true state)."""
    zero = torch.zeros(*env.batch_size, env.plant.state_dim, dtype=F64)
    return env.reset(TensorDict(observation=zero, batch_size=env.batch_size), set_state=True)


def drive(env, td, actions) -> list[TensorDict]:
    """Step ``env`` with the given ``(T, *B, m)`` actions (no resets); the ``"next"`` tensordicts."""
    out = []
    for u in actions:
        td["action"] = u
        td = env.step(td)
        out.append(td["next"].clone())
        td = td["next"]
    return out


@pytest.mark.parametrize("name", NAMES)
def test_all_off_is_the_nominal_env_bitwise(name):
    nominal = make_env(name, batch_size=[5], seed=3, x_limit=0.2)
    real = make_env(f"{name}_real", batch_size=[5], seed=3, x_limit=0.2, real={})
    torch.manual_seed(0)  # random actions come from the global RNG; both rollouts see the same ones
    r1 = nominal.rollout(400, break_when_any_done=False)
    torch.manual_seed(0)
    r2 = real.rollout(400, break_when_any_done=False)
    assert r1["next", "done"].any()  # resets happened along the way
    for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", "terminated")):
        assert torch.equal(r1[key], r2[key]), key
    assert torch.equal(r2["observation"], r2["true_state"])


def test_lag_step_response_is_first_order_at_the_sample_times():
    tau, dt, K = 0.05, 0.02, 30
    env = make_env("cartpole_real", batch_size=[1], seed=0, real={"actuator_tau": tau})
    steps = drive(env, at_rest(env), torch.ones(K, 1, 1, dtype=F64))
    t = dt * torch.arange(1, K + 1, dtype=F64)
    # the servo's output a(t) = 1 - exp(-t/tau) integrates into the cart's velocity exactly
    xdot = torch.stack([s["true_state"][0, 1] for s in steps])
    torch.testing.assert_close(xdot, t - tau * (1 - torch.exp(-t / tau)), rtol=0, atol=1e-12)
    # so the realized acceleration at the sample times is the first-order step response
    a = torch.diff(xdot, prepend=torch.zeros(1, dtype=F64)) / dt  # period means
    exact_mean = 1 + (tau / dt) * (torch.exp(-t / tau) - torch.exp(-(t - dt) / tau))
    torch.testing.assert_close(a, exact_mean, rtol=0, atol=1e-10)


def test_quantizer_resolution_and_velocities_by_differences():
    res_theta, res_x, dt = 2 * math.pi / 2400, 1e-3, 0.02
    real = {"angle_resolution": res_theta, "position_resolution": res_x, "velocity_from_differences": True}
    env = make_env("cartpole_real", batch_size=[4], seed=1, real=real)
    td = env.reset()
    steps = drive(env, td, 0.3 * torch.randn(40, 4, 1, generator=torch.Generator().manual_seed(0), dtype=F64))
    obs = torch.stack([s["observation"] for s in steps])
    true = torch.stack([s["true_state"] for s in steps])
    for j, res in ((0, res_x), (2, res_theta)):
        counts = obs[..., j] / res
        torch.testing.assert_close(counts, counts.round(), rtol=0, atol=1e-9)
        assert (obs[..., j] - true[..., j]).abs().max() <= res / 2 + 1e-12
        assert (obs[..., j] != true[..., j]).any()
        # the measured velocity is the finite difference of consecutive quantized positions
        torch.testing.assert_close(obs[1:, :, j + 1], (obs[1:, :, j] - obs[:-1, :, j]) / dt, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_delay_shifts_the_action_by_exactly_k_periods(name):
    k, T = 3, 25
    real_env = make_env(f"{name}_real", batch_size=[2], seed=0, real={"delay": k})
    nominal = make_env(name, batch_size=[2], seed=0)
    u = torch.randn(T, 2, 1, generator=torch.Generator().manual_seed(1), dtype=F64)
    shifted = torch.cat((torch.zeros(k, 2, 1, dtype=F64), u[:-k]))
    delayed = drive(real_env, at_rest(real_env), u)
    reference = drive(nominal, at_rest(nominal), shifted)
    for a, b in zip(delayed, reference):
        assert torch.equal(a["observation"], b["observation"])


@pytest.mark.parametrize("name", NAMES)
def test_friction_opposes_motion(name):
    friction = {"cart_viscous": 0.5, "cart_coulomb": 0.1, "joint_viscous": 0.2, "joint_coulomb": 0.05}
    true = (RealCartPole if name == "cartpole" else RealDoubleCartPole)(**friction)
    plain = make_plant(name)
    n = plain.state_dim
    vel = [plain.velocity_index, *true.angular_velocity_indices]
    u = torch.zeros(3, 1, dtype=F64)
    for j in vel:
        x = torch.zeros(3, n, dtype=F64)
        x[:, j] = torch.tensor([0.3, -0.3, 0.0], dtype=F64)
        change = true(x, u)[:, j] - plain(x, u)[:, j]  # velocity change friction adds over one period
        assert change[0] < 0 < change[1] and change[2] == 0, (j, change)


def test_sensor_and_action_noise_have_the_given_std():
    std = (1e-3, 0.0, 2e-3, 0.0)
    env = make_env("cartpole_real", batch_size=[50], seed=0, real={"sensor_noise_std": std, "action_noise_std": 0.5})
    steps = drive(env, at_rest(env), torch.zeros(40, 50, 1, dtype=F64))
    err = torch.stack([s["observation"] - s["true_state"] for s in steps]).reshape(-1, 4)
    torch.testing.assert_close(err.std(0), torch.tensor(std, dtype=F64), rtol=0.1, atol=0.0)
    xdot = torch.stack([s["true_state"][:, 1] for s in steps])
    realized = torch.diff(xdot, dim=0, prepend=torch.zeros(1, 50, dtype=F64)) / 0.02
    assert abs(realized.std().item() - 0.5) < 0.05


def test_impulses_kick_only_the_angular_velocities():
    dt = 0.02
    env = make_env("double_cartpole_real", batch_size=[3], seed=0, real={"impulse_rate": 1 / dt, "impulse_std": 0.1})
    nominal = make_env("double_cartpole", batch_size=[3], seed=0)
    kicked = drive(env, at_rest(env), torch.zeros(1, 3, 1, dtype=F64))[0]["true_state"]
    calm = drive(nominal, at_rest(nominal), torch.zeros(1, 3, 1, dtype=F64))[0]["observation"]
    diff = kicked - calm
    assert (diff[:, [4, 5]] != 0).all() and (diff[:, :4] == 0).all()


@pytest.mark.parametrize("name", [f"{n}_real" for n in NAMES])
def test_learner_model_and_true_plant_are_separate(name):
    env = make_env(name, batch_size=[2], seed=0)
    assert env.true_plant is not env.plant
    x = torch.full((2, env.plant.state_dim), 0.01, dtype=F64)
    u = torch.ones(2, 1, dtype=F64)
    before = env.plant.jacobians(x, u)
    # env.plant is the nominal model: LQR on it is the LQR of a fresh nominal plant
    torch.testing.assert_close(LQRPolicy(env.plant).K, LQRPolicy(make_plant(name.removesuffix("_real"))).K)
    with torch.no_grad():  # change the hidden plant's parameters
        for buf in env.true_plant.buffers():
            buf.mul_(1.5)
        for attr in ("gravity", "_ml_over_J"):
            if hasattr(env.true_plant, attr):
                setattr(env.true_plant, attr, 2 * getattr(env.true_plant, attr))
    assert not torch.equal(env.true_plant(x, u), env.plant(x, u))
    for a, b in zip(before, env.plant.jacobians(x, u)):
        assert torch.equal(a, b)


@pytest.mark.parametrize("name", [f"{n}_real" for n in NAMES])
@pytest.mark.parametrize("batch_size", [[], [3]])
def test_check_env_specs(name, batch_size):
    check_env_specs(make_env(name, batch_size=batch_size, seed=0))


@pytest.mark.parametrize("name", [f"{n}_real" for n in NAMES])
def test_elements_have_their_own_streams_and_partial_resets(name):
    zero = lambda td: td.set("action", torch.zeros(*td.batch_size, 1, dtype=F64))
    batched = make_env(name, batch_size=[4], seed=5).rollout(150, zero, break_when_any_done=False)
    alone = make_env(name, batch_size=[1], seed=7).rollout(150, zero, break_when_any_done=False)
    assert batched["next", "done"][2].any()  # element 2 failed and reset on its own
    # equal up to the batched matmul's rounding (the double link's x @ Ad^T), far below a quantizer step
    torch.testing.assert_close(batched["observation"][2], alone["observation"][0], rtol=0, atol=1e-12)
    torch.testing.assert_close(batched["true_state"][2], alone["true_state"][0], rtol=0, atol=1e-12)


def test_partial_reset_leaves_other_elements_untouched():
    env = make_env("cartpole_real", batch_size=[4], seed=0)
    td = env.reset()
    td["action"] = torch.zeros(4, 1, dtype=F64)
    nxt = env.step(td)["next"].clone()
    before = nxt["observation"].clone()
    nxt["_reset"] = torch.tensor([[False], [True], [False], [False]])
    after = env.reset(nxt, select_reset_only=True)  # what maybe_reset does
    keep = [0, 2, 3]
    assert torch.equal(after["observation"][keep], before[keep])
    assert not torch.equal(after["observation"][1], before[1])


def test_rng_state_round_trip_continues_the_noise_streams():
    env = make_env("cartpole_real", batch_size=[2], seed=0)
    for _ in range(5):
        env._draw()
    state = env.rng_state()
    first = torch.stack([env._draw() for _ in range(600)])  # crosses a block boundary
    env.set_rng_state(state)
    assert torch.equal(torch.stack([env._draw() for _ in range(600)]), first)


def every_imperfection(name: str, batch: int, seed: int) -> RealPendulumEnv:
    """The plant's rig preset with a delay of 2 periods too: every stage of the signal path on."""
    imp = replace(PRESETS[f"{name}_real"], delay=2)
    return RealPendulumEnv(make_plant(name), imperfections=imp, batch_size=[batch], seed=seed)


@pytest.mark.parametrize("name", NAMES)
def test_compiled_rig_step_equals_eager(name):
    eager, compiled = every_imperfection(name, 5, seed=3), every_imperfection(name, 5, seed=3).compile_dynamics()
    policy = LQRPolicy(eager.plant, R=1e-6, action_bound=eager.action_bound)  # fails with the delay
    a = eager.rollout(100, policy, break_when_any_done=False)
    b = compiled.rollout(100, policy, break_when_any_done=False)
    assert compiled._compiled_dynamics is not None  # compiled, no fallback
    assert a["next", "done"].any()  # elements failed and were reset, at the same steps in both
    assert torch.equal(a["next", "terminated"], b["next", "terminated"])
    # the generated code rounds differently from eager kernels; far below a quantizer step
    for key in ("observation", "true_state", ("next", "reward")):
        torch.testing.assert_close(b[key], a[key], rtol=0, atol=1e-12)


def test_advance_is_step_without_the_bookkeeping():
    env, twin = every_imperfection("cartpole", 3, seed=1), every_imperfection("cartpole", 3, seed=1)
    policy = LQRPolicy(env.plant, R=1.0, action_bound=env.action_bound).module
    td, obs = env.reset(), twin.reset()["observation"]
    for _ in range(40):  # no element fails before step 40 (no reset in either)
        u = policy(td["observation"])
        td = step_mdp(env.step(td.set("action", u)))
        x_next, obs = twin.advance(u)
        assert torch.equal(x_next, td["true_state"]) and torch.equal(obs, td["observation"])
    assert not env.failed(td["true_state"]).any()
    with pytest.raises(ValueError, match=r"action must have shape \(3, 1\), got \(1,\)"):
        twin.advance(torch.zeros(1, dtype=F64))
    replica = env.compile_dynamics().replica([7], max_steps=9)
    assert replica.batch_size == (7,) and replica.max_steps == 9 and replica.imperfections == env.imperfections
    assert replica._compiled_dynamics is env._compiled_dynamics  # a rig's step reads only its constants


@pytest.mark.parametrize("name", [f"{n}_real" for n in NAMES])
def test_config_presets_are_the_python_presets(name):
    cfg = OmegaConf.load(files("torchrl_kdhp.conf").joinpath(f"env/{name}.yaml"))
    assert Imperfections.from_dict(OmegaConf.to_container(cfg.real)) == PRESETS[name]
    assert isinstance(make_env(name), RealPendulumEnv)


@pytest.mark.parametrize(
    "real, field",
    [
        ({"sensor_noise_std": [-0.1, 0.0, 0.0, 0.0]}, "sensor_noise_std"),
        ({"sensor_noise_std": [0.1, 0.0]}, "sensor_noise_std"),
        ({"action_noise_std": -1.0}, "action_noise_std"),
        ({"delay": -1}, "delay"),
        ({"delay": 1.5}, "delay"),  # a wrong type: TypeError
        ({"actuator_tau": 0.0}, "actuator_tau"),
        ({"actuator_tau": -0.01}, "actuator_tau"),
        ({"angle_resolution": -1.0}, "angle_resolution"),
        ({"cart_coulomb": -0.1}, "cart_coulomb"),
        ({"impulse_rate": -1.0}, "impulse_rate"),
        ({"mismatch": {"pole_mass": 0.0}}, "mismatch.pole_mass"),
        ({"mismatch": {"A_scale": 1.1}}, "mismatch.A_scale"),
        ({"wind": 1.0}, "wind"),
    ],
)
def test_bad_values_raise_naming_the_field(real, field):
    wrong_type = real == {"delay": 1.5}
    with pytest.raises(TypeError if wrong_type else ValueError, match=field.replace(".", r"\.")):
        make_env("cartpole_real", real=real)


def test_bad_config_block_is_rejected_naming_the_key():
    from hydra import compose, initialize_config_module

    from torchrl_kdhp.experiment import validate

    with initialize_config_module("torchrl_kdhp.conf", version_base=None):
        validate(compose("config", overrides=["env=double_cartpole_real"]))
        bad = compose("config", overrides=["env=cartpole_real", "env.real.actuator_tau=0"])
    with pytest.raises(ValueError, match=r"config key env\.real\.actuator_tau must be"):
        validate(bad)


def kalman_gain_by_iteration(A, Q, C, r, iterations=20000):
    """The Kalman filter's gain by its covariance recursion from P = I, run to its fixed point."""
    n = A.shape[0]
    R, P = torch.diag(r**2), torch.eye(n, dtype=F64)
    for _ in range(iterations):
        K = P @ C.T @ torch.linalg.inv(C @ P @ C.T + R)
        P = A @ (P - K @ C @ P) @ A.T + Q  # update, then predict: P is the prediction's covariance
    return P @ C.T @ torch.linalg.inv(C @ P @ C.T + R)


@pytest.mark.parametrize("name", NAMES)
def test_the_estimators_gain_is_the_kalman_filters_steady_state(name):
    estimator = {"kind": "kalman", "process_std": 0.7, "joint_std": 0.5}
    env = make_env(f"{name}_real", batch_size=[1], estimator=estimator)
    (A, B), dt = env.plant.linearize(), env.plant.dt
    pos = [env.plant.position_index, *env.plant.angle_indices]
    vel = [env.plant.velocity_index, *env.true_plant.angular_velocity_indices]
    C = torch.zeros(len(pos), A.shape[0], dtype=F64)
    C[range(len(pos)), pos] = 1.0
    G = torch.zeros(A.shape[0], len(pos) - 1, dtype=F64)  # a white angular acceleration on each joint
    for j, (p, v) in enumerate(zip(pos[1:], vel[1:], strict=True)):
        G[p, j], G[v, j] = dt**2 / 2, dt
    Q = 0.7**2 * B @ B.T + 0.5**2 * G @ G.T  # and the cart's realized acceleration, through B
    imp = env.imperfections  # the encoders' noise: a quantizer's variance res^2 / 12 plus the readout noise
    res = torch.tensor([imp.position_resolution] + [imp.angle_resolution] * (len(pos) - 1), dtype=F64)
    r = (res**2 / 12 + torch.tensor(imp.sensor_noise_std, dtype=F64)[pos] ** 2).sqrt()
    expected = kalman_gain_by_iteration(A, Q, C, r)
    torch.testing.assert_close(env._gain, expected, rtol=1e-7, atol=1e-9)
    given = make_env(f"{name}_real", estimator={**estimator, "measurement_std": r.tolist()})
    torch.testing.assert_close(given._gain, env._gain, rtol=1e-12, atol=0)


@pytest.mark.parametrize("name", NAMES)
def test_the_estimator_is_exact_where_the_rig_is_the_model(name):
    """All imperfections off: the model's prediction is the true next state, so every estimate is the true
    state exactly (the encoders' innovation is zero), across failures and resets."""
    env = make_env(f"{name}_real", batch_size=[5], seed=3, x_limit=0.2, real={}, estimator={"kind": "kalman"})
    nominal = make_env(name, batch_size=[5], seed=3, x_limit=0.2)
    torch.manual_seed(0)
    r1 = nominal.rollout(400, break_when_any_done=False)
    torch.manual_seed(0)
    r2 = env.rollout(400, break_when_any_done=False)
    assert r2["next", "done"].any()
    for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", "terminated")):
        assert torch.equal(r1[key], r2[key]), key
    assert torch.equal(r2["observation"], r2["true_state"])


@pytest.mark.parametrize("name", NAMES)
def test_the_estimator_that_models_the_servo_is_exact_where_the_servo_is_the_rigs_only_imperfection(name):
    """The servo's lag alone, and an estimator assuming the servo's own time constant: its servo state follows
    the rig's hidden one from the commands alone and its prediction is the true next state, so every estimate
    is the true state exactly; an estimator assuming an ideal servo (or another time constant) is not exact."""
    real = {"actuator_tau": 0.01}
    exact = make_env(f"{name}_real", batch_size=[5], seed=3, x_limit=0.2, real=real,
                     estimator={"kind": "kalman", "actuator_tau": 0.01})  # fmt: skip
    torch.manual_seed(0)
    r = exact.rollout(400, break_when_any_done=False)
    assert r["next", "done"].any()
    assert torch.equal(r["observation"], r["true_state"]) and torch.equal(exact._act_hat, exact._act)
    for tau in (None, 0.02):
        other = make_env(f"{name}_real", batch_size=[5], seed=3, x_limit=0.2, real=real,
                         estimator={"kind": "kalman", "actuator_tau": tau})  # fmt: skip
        torch.manual_seed(0)
        r = other.rollout(50, break_when_any_done=False)
        assert (r["observation"] - r["true_state"]).abs().amax() > 1e-6, tau


@pytest.mark.parametrize("name", NAMES)
def test_the_estimators_angular_velocities_are_closer_to_the_truth_than_the_encoders_differences(name):
    """On the preset rig, along one true trajectory (both rigs driven by the same commands, drawn from the same
    streams), the estimate's angular velocities are nearer the true ones than the differences of the quantized
    angles (one count per period is 0.13 rad/s). The cart's fine encoder (0.1 mm) leaves its differenced
    velocity within 0.004 m/s on the single link, where the estimate, whose model misses the servo's lag, is
    not nearer."""
    raw = make_env(f"{name}_real", batch_size=[8], seed=5)
    est = make_env(f"{name}_real", batch_size=[8], seed=5, estimator={"kind": "kalman"})
    policy = LQRPolicy(raw.plant, R=1e-3, action_bound=raw.action_bound).module
    obs, _ = raw.reset()["observation"], est.reset()
    errors = {"raw": [], "est": []}
    for k in range(600):
        u = policy(obs)
        x, obs = raw.advance(u)
        x_est, estimate = est.advance(u)
        assert torch.equal(x, x_est)  # the same true trajectory
        if k >= 100:
            errors["raw"].append(obs - x)
            errors["est"].append(estimate - x)
    assert not raw.failed(x).any()
    angular = raw.true_plant.angular_velocity_indices
    rms = {k: torch.stack(v)[..., angular].pow(2).mean(dim=(0, 1)).sqrt() for k, v in errors.items()}
    assert (rms["est"] < 0.8 * rms["raw"]).all(), rms


def test_the_estimator_goes_with_the_replica_and_compiles():
    env = make_env("double_cartpole_real", batch_size=[4], seed=2, estimator={"kind": "kalman"})
    twin = make_env("double_cartpole_real", batch_size=[4], seed=2, estimator={"kind": "kalman"}).compile_dynamics()
    policy = LQRPolicy(env.plant, R=1e-3, action_bound=env.action_bound)
    a = env.rollout(60, policy, break_when_any_done=False)
    b = twin.rollout(60, policy, break_when_any_done=False)
    assert twin._compiled_dynamics is not None
    for key in ("observation", "true_state", ("next", "reward")):
        torch.testing.assert_close(b[key], a[key], rtol=0, atol=1e-12)  # generated code rounds differently
    replica = twin.replica([3])
    assert replica.estimator == env.estimator and torch.equal(replica._gain, env._gain)
    assert replica._gain is twin._gain  # the parent's, not solved again


@pytest.mark.parametrize(
    "estimator, message",
    [
        ({"kind": "kalman", "process_std": 0.0}, "process_std must be a number > 0"),
        ({"kind": "kalman", "process_std": -1.0}, "process_std must be a number > 0"),
        ({"kind": "kalman", "joint_std": -1.0}, "joint_std must be a number >= 0"),
        ({"kind": "kalman", "measurement_std": [1e-4, -1.0]}, "measurement_std"),
        ({"kind": "kalman", "measurement_std": [1e-4, 1e-3, 1e-3]}, "measurement_std must have 2 entries"),
        ({"kind": "kalman", "actuator_tau": 0.0}, "actuator_tau must be null or a number > 0"),
        ({"kind": "luenberger"}, "kind must be one of"),
        ({"kind": "kalman", "gain": 1.0}, "gain is not an estimator setting"),
    ],
)
def test_bad_estimator_values_raise_naming_the_setting(estimator, message):
    with pytest.raises(ValueError, match=message):
        make_env("cartpole_real", estimator=estimator)


def test_the_estimators_config_block_is_checked_before_any_work():
    from hydra import compose, initialize_config_module

    from torchrl_kdhp.experiment import validate
    from torchrl_kdhp.training.agents import build_env

    with initialize_config_module("torchrl_kdhp.conf", version_base=None):
        validate(compose("config", overrides=["env=double_cartpole_real", "env.estimator.kind=kalman"]))
        servo = compose("config", overrides=["env=double_cartpole_real", "env.estimator.kind=kalman",
                                             "env.estimator.actuator_tau=${env.real.actuator_tau}"])  # fmt: skip
        bad = compose("config", overrides=["env=cartpole_real", "env.estimator.kind=kalman", "env.estimator.process_std=0"])
        short = compose("config", overrides=["env=double_cartpole_real", "env.estimator.kind=kalman",
                                             "env.estimator.measurement_std=[1e-4,1e-3]"])  # fmt: skip
        nominal = compose("config", overrides=["env=cartpole", "+env.estimator.kind=kalman"])
    validate(servo)  # an interpolation, resolved: the rig's own servo constant
    assert build_env(servo, [0]).estimator.actuator_tau == PRESETS["double_cartpole_real"].actuator_tau
    with pytest.raises(ValueError, match=r"config key env\.estimator\.process_std must be"):
        validate(bad)
    with pytest.raises(ValueError, match=r"config key env\.estimator\.measurement_std"):
        validate(short)
    with pytest.raises(ValueError, match=r"config key env\.estimator applies only to"):
        validate(nominal)
    with pytest.raises(ValueError, match="estimator applies to the emulated rigs"):
        make_env("cartpole", estimator={"kind": "kalman"})


def test_runs_without_an_estimator_keep_the_settings_of_runs_made_before_it_existed():
    """A rig's ``env.estimator`` with kind null (whatever its other keys) resolves to the settings of a config
    without the block, so run directories made before it existed still match; a kalman estimator does not."""
    from hydra import compose, initialize_config_module

    from torchrl_kdhp.experiment import run_settings

    with initialize_config_module("torchrl_kdhp.conf", version_base=None):
        off = compose("config", overrides=["env=cartpole_real", "algo=kdhp", "env.estimator.kind=null"])
        before = compose("config", overrides=["env=cartpole_real", "algo=kdhp", "~env.estimator"])
        on = compose("config", overrides=["env=cartpole_real", "algo=kdhp"])
        before_tau = compose("config", overrides=["env=cartpole_real", "algo=kdhp"])
        servo = compose("config", overrides=["env=cartpole_real", "algo=kdhp", "env.estimator.actuator_tau=0.01"])
    with open_dict(before_tau):  # a run made before the key existed (Hydra's ~key does not delete a null value)
        del before_tau.env.estimator["actuator_tau"]
    assert off.env.estimator.process_std == 0.3  # the single-link rig's KDHP estimator, turned off
    assert run_settings(off) == run_settings(before)
    assert run_settings(on)["env.estimator.kind"] == "kalman" and run_settings(on) != run_settings(before)
    assert run_settings(on) == run_settings(before_tau) != run_settings(servo)  # an ideal servo: as before the key
