"""TorchRL's PPO on gymnasium's Pendulum-v1 with the kernel critic as its value network, against its MLP critic.

The agent is TorchRL's own (``GymEnv``, ``Collector``, ``GAE``, ``ClipPPOLoss``, a replay buffer of the batch);
only the value network changes, the rest of the loop is the same for every critic:

- ``mlp``: TorchRL's usual ``ValueOperator`` of an MLP, trained by ``ClipPPOLoss``'s ``loss_critic``;
- ``kernel-grad``: a ``KernelCritic(out_dim=1, trainable=True)`` in the same place, trained by the same
  ``loss_critic`` and optimizer (its weights are parameters); its dictionary grows by the ALD test on each
  collected batch;
- ``kernel``: the same critic learned in closed form: after GAE has written each batch's ``value_target``,
  :class:`torchrl_kdhp.objectives.KernelValueLoss` grows the dictionary and takes one block RLS step towards
  the targets (forgetting 0.5 per batch, bounded), and ``ClipPPOLoss`` has no critic term.

Each run reports the mean return of its last five batches, the deterministic policy's return over ten
evaluation episodes after the budget, and the critic's error on batches it has not yet learned from; the rows are appended to ``--out`` as JSON lines (a run is written when it
ends, so an interrupted sweep keeps its finished runs).

    python scripts/pendulum_ppo.py --critic mlp kernel kernel-grad --seeds 0 1 2 --frames 100000
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.kernels import GaussianKernel
from torchrl_kdhp.objectives import KernelValueLoss

CRITICS = ("mlp", "kernel", "kernel-grad")


KERNEL_DEFAULTS = {"sigma": 0.35, "ald_threshold": 0.05, "capacity": 400, "forgetting": 0.5, "p0": 100.0}


def make_critic(kind: str, obs_dim: int, **kernel) -> TensorDictModule:
    """The value network ``V(observation) -> state_value`` of each kind (see the module's docstring);
    ``kernel`` overrides :data:`KERNEL_DEFAULTS` for the kernel critics."""
    if kind == "mlp":
        net = MLP(in_features=obs_dim, out_features=1, num_cells=[64, 64], activation_class=nn.Tanh)
    else:  # Pendulum's observation (cos, sin, angular velocity in [-8, 8]): the velocity scaled to [-1, 1]
        k = KERNEL_DEFAULTS | kernel
        net = KernelCritic(kernel=GaussianKernel(sigma=k["sigma"], scale=[1.0, 1.0, 8.0]), in_dim=obs_dim, out_dim=1,
                           capacity=k["capacity"], ald_threshold=k["ald_threshold"], forgetting=k["forgetting"],
                           bounded_forgetting=k["forgetting"] < 1, p0=k["p0"], trainable=kind == "kernel-grad",
                           dtype=torch.float32)  # fmt: skip
    return ValueOperator(net, in_keys=["observation"])


def make_actor(env) -> ProbabilisticActor:
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    net = nn.Sequential(MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=[64, 64], activation_class=nn.Tanh),
                        NormalParamExtractor())  # fmt: skip
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, spec=env.action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=True,
    )  # fmt: skip


def train(critic_kind: str, seed: int, frames: int, *, frames_per_batch: int = 1000, epochs: int = 10,
          minibatch: int = 64, lr: float = 1e-3, gamma: float = 0.9, lmbda: float = 0.95,
          eval_episodes: int = 10, kernel: dict | None = None, critic_lr: float | None = None) -> dict:  # fmt: skip
    """One PPO run; returns its row (``final_return``: the deterministic policy's mean episode return after the
    budget; ``last_batches_return``: the mean per-episode return of the last five collected batches;
    ``value_error``: the root mean square of GAE's value target minus the critic's value on each of the last
    five batches, before the critic learned from it)."""
    if critic_kind not in CRITICS:
        raise ValueError(f"critic must be one of {CRITICS}, got {critic_kind!r}")
    torch.manual_seed(seed)
    env = GymEnv("Pendulum-v1")
    env.set_seed(seed)
    actor = make_actor(env)
    kernel_settings = KERNEL_DEFAULTS | (kernel or {})
    critic = make_critic(critic_kind, env.observation_spec["observation"].shape[-1], **kernel_settings)
    closed_form = critic_kind == "kernel"
    kernel_critic = critic.module if critic_kind != "mlp" else None
    advantage = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0, critic_coeff=0.0 if closed_form else 1.0,
                       loss_critic_type="smooth_l1")  # fmt: skip
    value_loss = KernelValueLoss(critic, gamma=gamma, block=True, grow_dictionary=False) if closed_form else None
    critic_params = list(critic.parameters())
    ids = {id(p) for p in critic_params}
    groups = [{"params": [p for p in loss.parameters() if id(p) not in ids]}]
    if critic_params:
        groups.append({"params": critic_params, "lr": lr if critic_lr is None else critic_lr})
    optim = torch.optim.Adam(groups, lr=lr)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=minibatch)  # fmt: skip
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=frames)
    returns, value_errors, start = [], [], time.perf_counter()
    for batch in collector:
        if kernel_critic is not None:
            kernel_critic.add_to_dictionary(batch["observation"])  # ALD on the batch, before GAE reads V
        with torch.no_grad():
            advantage(batch)
        # the critic's error on a batch it has not learned from yet: its generalization, before this batch's update
        value_errors.append((batch["value_target"] - batch["state_value"]).square().mean().sqrt().item())
        if closed_form:
            value_loss.update_critic(batch)  # one block RLS step towards GAE's value targets
            with torch.no_grad():
                advantage(batch)  # the advantages with the updated critic
        rewards = batch["next", "reward"].sum().item()
        episodes = max(int(batch["next", "done"].sum()), 1)
        returns.append(rewards / episodes)
        buffer.extend(batch.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames_per_batch // minibatch):
                out = loss(buffer.sample())
                total = out["loss_objective"] + (out["loss_critic"] if not closed_form else 0.0)
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
    collector.shutdown()
    wall = time.perf_counter() - start
    eval_env = GymEnv("Pendulum-v1")
    eval_env.set_seed(10_000 + seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        final = [eval_env.rollout(200, actor)["next", "reward"].sum().item() for _ in range(eval_episodes)]
    return {
        "critic": critic_kind, "seed": seed, "frames": frames, "final_return": sum(final) / len(final),
        "last_batches_return": sum(returns[-5:]) / len(returns[-5:]),
        "value_error": sum(value_errors[-5:]) / len(value_errors[-5:]), "wall_s": round(wall, 1),
        "dict_size": None if kernel_critic is None else int(kernel_critic.size),
        "kernel": None if kernel_critic is None else kernel_settings,
        "critic_lr": None if closed_form else (lr if critic_lr is None else critic_lr),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--critic", nargs="+", choices=CRITICS, default=list(CRITICS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=100_000)
    p.add_argument("--out", type=Path, default=Path("outputs/pendulum_ppo.jsonl"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--critic-lr", type=float, default=None, help="Adam's rate for a gradient critic (default: the actor's, 1e-3)")
    for name, default in KERNEL_DEFAULTS.items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(default), default=default, help="kernel critics' setting")
    p.add_argument("--summary-only", action="store_true", help="print the table of --out's rows with --frames, run nothing")
    args = p.parse_args(argv)
    if args.summary_only:
        print(summary([json.loads(line) for line in args.out.read_text().splitlines() if line.strip()], args.frames))
        return
    if args.frames < 1000:
        p.error(f"--frames must be at least one batch, 1000, got {args.frames}")
    torch.set_num_threads(args.threads)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        for kind in args.critic:
            row = train(kind, seed, args.frames, kernel={k: getattr(args, k) for k in KERNEL_DEFAULTS}, critic_lr=args.critic_lr)
            with args.out.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)
    rows = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    print(summary(rows, args.frames))


def summary(rows: list[dict], frames: int) -> str:
    """A markdown table of the rows with ``frames``: per critic, the runs and the mean (sample standard deviation)
    of the final return, the last batches' return, the value error and the wall time."""

    def stat(values: list[float]) -> str:
        mean = sum(values) / len(values)
        sd = math.sqrt(sum((v - mean) ** 2 for v in values) / max(len(values) - 1, 1))
        return f"{mean:.1f} ({sd:.1f})"

    lines = ["| critic | runs (seeds) | final return | last 5 batches' return | value error | wall s |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    variants = sorted({(r["critic"], r.get("critic_lr")) for r in rows if r["frames"] == frames},
                      key=lambda v: (CRITICS.index(v[0]), v[1] or 0.0))  # fmt: skip
    for kind, critic_lr in variants:
        mine = [r for r in rows if (r["critic"], r.get("critic_lr")) == (kind, critic_lr) and r["frames"] == frames]
        seeds = ", ".join(str(r["seed"]) for r in mine)
        cols = [stat([r[k] for r in mine]) for k in ("final_return", "last_batches_return", "value_error", "wall_s")]
        label = kind if critic_lr is None else f"{kind}, critic lr {critic_lr:g}"
        lines.append(f"| {label} | {len(mine)} ({seeds}) | " + " | ".join(cols) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
