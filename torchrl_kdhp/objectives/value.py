"""KernelValueLoss: the closed-form TD loss of a scalar kernel critic V(x) (kernel HDP's critic)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator

from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.objectives.common import read_key, samples_first
from torchrl_kdhp.validation import BOOL, check, number


class _RunsLast(nn.Module):
    """A kernel critic evaluated on ``(*B, *S, m)`` inputs (TorchRL's ``[R, T]`` layout): ``(*B, *S, 1)``."""

    def __init__(self, critic: KernelCritic) -> None:
        super().__init__()
        self.critic = critic

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        nb, ns = len(self.critic.batch_shape), x.ndim - 1 - len(self.critic.batch_shape)
        if nb == 0 or ns == 0:
            return self.critic(x)
        order = (*range(nb, nb + ns), *range(nb), x.ndim - 1)  # (*S, *B, m)
        back = (*range(ns, ns + nb), *range(ns), x.ndim - 1)
        return self.critic(x.permute(order)).permute(back)


class KernelValueLoss(LossModule):
    """A scalar kernel critic ``V(x)`` (``KernelCritic(out_dim=1)``) as a TorchRL value loss.

    The critic of kernel HDP (KHDP: Xu, Hou, Lian & He, "Online learning control using adaptive critic designs
    with sparse kernel machines", IEEE TNNLS 2013): ``V(x) = sum_i alpha_i k(x, x_i)`` over an ALD-sparsified
    dictionary, learned in closed form by :meth:`update_critic` (no optimizer), or by gradient through
    ``loss_value`` when the critic is ``trainable``. ``V`` estimates the discounted sum of ``("next",
    "reward")`` as TorchRL's value estimators do (pass ``-cost`` as the reward for a cost-to-go).

    :meth:`update_critic` runs the ALD test on the observations (when ``grow_dictionary``), then moves
    ``V(x_t)`` towards its target:

    - with the default TD(0) estimator and ``block=False``, one kernel RLS-TD step per transition, in the
      tensordict's order (a rollout in time order): ``V(x_t) ~ r_t + gamma V(x_{t+1})``, no cost-to-go past
      ``("next", "terminated")``, each step bootstrapping on the weights the steps before it left (the
      companion paper's online KHDP critic; a shuffled replay sample is learned in the order given);
    - otherwise, every target is computed first, by the loss's value estimator (TorchRL's TD(0), TD(1),
      TD(lambda) or GAE, :meth:`make_value_estimator`; a ``value_target`` already in the tensordict, as a
      PPO loop's GAE writes it, is used as it is), with the weights before the update, then one regression
      step towards them: a block RLS step of the whole batch with ``block=True`` (a minibatch or a replay
      sample, order-independent with ``forgetting = 1``), or one RLS step per sample.

    :meth:`forward` gives ``loss_value``, the mean of ``(target - V(x))^2 / 2`` (its gradient reaches the
    weights when the critic is ``trainable``), and ``td_error``, the root mean square of that error.

    Args:
        value_network (KernelCritic with ``out_dim=1``, or a TensorDictModule wrapping one): ``V(x)``, one critic
            or a batch of independent ones (``batch_shape B``).

    Keyword Args:
        gamma (float): discount in (0, 1]. Default 0.99 (TorchRL's).
        grow_dictionary (bool): run the ALD test on every ``x_t`` of :meth:`update_critic`'s batch. Default True.
        block (bool): learn a batch as one block step (see above). Default False.
        runs_first (bool): the tensordict's batch is ``(*B, *S)`` (TorchRL's ``[R, T]`` rollouts) instead of
            ``(*S, *B)``. TorchRL's multi-step estimators take time as the last batch dim: with a batched critic
            use ``runs_first=True`` for them. Default False.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_kdhp.critics import KernelCritic
        >>> from torchrl_kdhp.kernels import GaussianKernel
        >>> from torchrl_kdhp.objectives import KernelValueLoss
        >>> env = GymEnv("Pendulum-v1")
        >>> critic = KernelCritic(kernel=GaussianKernel(sigma=0.5), in_dim=3, out_dim=1, capacity=100,
        ...                       dtype=torch.float32)
        >>> loss = KernelValueLoss(critic, gamma=0.9, block=True)
        >>> rollout = env.rollout(50)
        >>> before = loss(rollout)["td_error"]
        >>> metrics = loss.update_critic(rollout)
        >>> bool(loss(rollout)["td_error"] < before), int(critic.size) > 0
        (True, True)
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads and writes.

        Attributes:
            observation (NestedKey): the state ``x_t``; ``x_{t+1}`` is ``("next", observation)``. Default
                ``"observation"``.
            reward (NestedKey): read from ``("next", reward)``. Default ``"reward"``.
            done (NestedKey): the trajectory ends (``("next", done)``). Default ``"done"``.
            terminated (NestedKey): ``x_{t+1}`` is terminal (``("next", terminated)``). Default ``"terminated"``.
            value (NestedKey): where ``V(x)`` is written. Default ``"state_value"``.
            value_target (NestedKey): the regression target. Default ``"value_target"``.
            advantage (NestedKey): written by the value estimators. Default ``"advantage"``.
        """

        observation: NestedKey = "observation"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        value: NestedKey = "state_value"
        value_target: NestedKey = "value_target"
        advantage: NestedKey = "advantage"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda, ValueEstimators.GAE)
    out_keys = ["loss_value", "td_error", "dict_size"]

    def __init__(
        self,
        value_network: KernelCritic | TensorDictModule,
        *,
        gamma: float = 0.99,
        grow_dictionary: bool = True,
        block: bool = False,
        runs_first: bool = False,
    ) -> None:
        super().__init__()
        critic = value_network.module if isinstance(value_network, TensorDictModule) else value_network
        critic = critic.critic if isinstance(critic, _RunsLast) else critic
        if not isinstance(critic, KernelCritic):
            raise TypeError(f"value_network must be a KernelCritic (or a TensorDictModule of one), got {type(critic).__name__}")
        if critic.out_dim != 1:
            raise ValueError(f"value_network must be a scalar critic V(x), out_dim=1, got out_dim={critic.out_dim}")
        self.gamma = float(check("gamma", gamma, number(0, 1, low_open=True)))
        self.grow_dictionary = check("grow_dictionary", grow_dictionary, BOOL)
        self.block = check("block", block, BOOL)
        self.runs_first = check("runs_first", runs_first, BOOL)
        if isinstance(value_network, TensorDictModule):
            self.critic_network = value_network
            self.set_keys(observation=value_network.in_keys[0], value=value_network.out_keys[0])
        else:
            net = _RunsLast(critic) if runs_first else critic
            self.critic_network = TensorDictModule(net, in_keys=[self.tensor_keys.observation], out_keys=[self.tensor_keys.value])
        self.kernel_critic = critic

    # ------------------------------------------------------------------ TorchRL's plumbing
    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys the loss reads (``done``, ``terminated`` and ``value_target`` are optional)."""
        k = self.tensor_keys
        keys = {k.observation, ("next", k.observation), ("next", k.reward), ("next", k.done), ("next", k.terminated),
                k.value_target}  # fmt: skip
        return sorted((unravel_key(key) for key in keys), key=str)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            k = self.tensor_keys
            self._value_estimator.set_keys(
                advantage=k.advantage, value_target=k.value_target, value=k.value, reward=k.reward, done=k.done,
                terminated=k.terminated,
            )  # fmt: skip

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """TorchRL's value estimator for the targets (TD(0) by default; TD(1), TD(lambda) and GAE too)."""
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        k = self.tensor_keys
        dispatch_value_estimator(
            self, value_type, supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys={"advantage": k.advantage, "value_target": k.value_target, "value": k.value,
                         "reward": k.reward, "done": k.done, "terminated": k.terminated},
            **hp,
        )  # fmt: skip
        return self

    # ------------------------------------------------------------------ the updates
    def samples_first(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict`` with batch ``(*S, *B)``, ``B`` the critic's ``batch_shape`` (a view when ``runs_first``);
        a ``ValueError`` names the shapes when it has no ``B``."""
        return samples_first(self, tensordict, self.kernel_critic.batch_shape, self.runs_first, "critic")

    def _read(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        return read_key(self, tensordict, key, "observation=..., reward=...")

    def _flag(self, td: TensorDictBase, key: NestedKey) -> torch.Tensor | None:
        value = td.get(("next", key), None)
        return None if value is None else value.reshape(td.batch_size)

    def value_target(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The regression target ``(*batch, 1)`` in the tensordict's own layout: its ``value_target`` if it holds
        one, else the value estimator's, computed with the current weights (no gradient)."""
        target = tensordict.get(self.tensor_keys.value_target, None)
        if target is None:
            for key in (self.tensor_keys.observation, ("next", self.tensor_keys.observation), ("next", self.tensor_keys.reward)):
                self._read(tensordict, key)
            with torch.no_grad():
                target = self.value_estimator.value_estimate(tensordict.copy())
        return target.detach()

    @torch.no_grad()
    def update_critic(self, tensordict: TensorDictBase) -> TensorDictBase:
        """ALD growth and the closed-form step towards the targets (see the class); returns ``td_error`` (the
        root mean square of target - V(x) before the step) and ``dict_size`` (the mean dictionary size)."""
        td = self.samples_first(tensordict)
        critic, k = self.kernel_critic, self.tensor_keys
        x = self._read(td, k.observation)
        sequential_td0 = not self.block and self.value_type == ValueEstimators.TD0 and k.value_target not in td.keys(True)
        if self.grow_dictionary:
            critic.add_to_dictionary(x)  # eqs. (9)-(12)
        if sequential_td0:
            reward = self._read(td, ("next", k.reward)).reshape(*td.batch_size, 1).to(x.dtype)
            err = critic.td_update(x, self._read(td, ("next", k.observation)), reward, gamma=self.gamma,
                                   done=self._flag(td, k.done), terminal=self._flag(td, k.terminated))  # fmt: skip
        else:
            target = self.value_target(tensordict)
            target = self.samples_first(tensordict.empty().set("t", target)).get("t").reshape(*td.batch_size, 1)
            err = critic.rls_update(x, target.to(x.dtype), block=self.block)
        return TensorDict(self._metrics(err), batch_size=[])

    def _metrics(self, err: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"td_error": err.square().mean().sqrt(), "dict_size": self.kernel_critic.size.to(err.dtype).mean()}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = self.value_target(tensordict)
        value = self.critic_network(tensordict.select(*self.critic_network.in_keys).copy()).get(self.tensor_keys.value)
        err = target.to(value.dtype) - value
        out = self._metrics(err.detach())
        return TensorDict({"loss_value": 0.5 * err.square().mean(), **out}, batch_size=[])
