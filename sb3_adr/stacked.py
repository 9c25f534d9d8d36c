"""Several seeds of one task: their policies trained at once, as one batched model.

A policy update at batch 64 is bound by per-operation overhead, not arithmetic (docs/performance.md): the
256-wide matmuls take a small part of its ~1 ms. Stacking the policies of S seeds along a leading dimension
(weights ``(S, out, in)``, batches ``(S, 64, obs)``, ``torch.baddbmm``) does S updates for about the overhead
of one. The arithmetic of each seed is unchanged:

- each model draws its batch indices from its own generator, in the same order as ``ADR.learn``;
- the summed loss gives every seed's slice of the stacked parameters exactly that seed's gradient;
- Adam is elementwise, so one Adam over the stacked parameters is S separate Adams (same hyper-parameters);

so a stacked run follows its separate run up to floating-point rounding (batched and plain matmuls add in a
different order), which ``tests/test_stacked.py`` checks, together with the statistics of longer runs.
The trained parameters, optimizer state and update counters are written back into each model, which then
predicts, saves and continues training on its own.

DWBC's discriminators, which train with the policies (one step each per update), are stacked the same way.
The estimators are not stacked: they are matmul-bound at batch 64 and a batched matmul of stacked 750-wide
layers is slower on CPU than separate ones (docs/performance.md). ``"max_expert_density"`` backpropagates
through each seed's own expert estimator, so it is not supported here; train those models with ``learn``.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Sequence

import torch as th
from torch import nn

from sb3_adr.adr import ADR
from sb3_adr.discriminators import dwbc_step
from sb3_adr.objectives import get_objective


def learn_stacked(
    models: Sequence[ADR],
    total_timesteps: int,
    log_interval: int = 1000,
    tb_log_name: str = "ADR",
    reset_num_timesteps: bool = True,
) -> list[ADR]:
    """``model.learn(total_timesteps, ...)`` for every model, as one batched computation.

    The models must be seeds of one configuration on the same data: same objective, batch size, policy
    architecture and optimizer settings, same D and D*. Each keeps its own estimators, W and generator.
    Callbacks are not supported (evaluate between calls, as ``benchmarks/run_all.py`` does).

    :param models: the ADR models (phases 1 and 2 are run first for those that need them, one by one)
    :param total_timesteps: policy updates for each model
    :param log_interval: updates between log lines (each model logs to its own logger)
    :param tb_log_name: TensorBoard run name
    :param reset_num_timesteps: restart the models' update counters
    :return: the models, trained
    """
    models = list(models)
    if not (isinstance(log_interval, int) and log_interval > 0):
        raise ValueError(f"`log_interval` must be a positive integer, got {log_interval!r}.")
    _check_compatible(models)
    if not reset_num_timesteps and len({model.num_timesteps for model in models}) != 1:
        raise ValueError(
            "learn_stacked: the models are at different update counts "
            f"({[model.num_timesteps for model in models]}); stack only models trained in step."
        )
    for model in models:
        model.training_data()
    _check_same_data(models)  # before phases 1-2, which may take minutes
    stops = [model.setup_policy_phase(total_timesteps, reset_num_timesteps, tb_log_name) for model in models]
    coefficients = th.stack([c.to(models[0].device) for _, c, _ in stops])
    weights = [w for _, _, w in stops]
    stacked = _StackedPolicies(models)
    try:
        stacked.train(stops[0][0], log_interval, coefficients, None if weights[0] is None else th.stack(weights))
    finally:
        stacked.write_back()
    return models


def _check_compatible(models: list[ADR]) -> None:
    """Refuse models that cannot share one batched computation, naming the setting that differs."""
    if not models:
        raise ValueError("learn_stacked needs at least one model.")
    for model in models:
        if not isinstance(model, ADR):
            raise TypeError(f"learn_stacked trains ADR models, got {type(model).__name__}.")
    if len({id(model) for model in models}) != len(models):
        raise ValueError("learn_stacked: the same model is passed twice; pass each seed's model once.")
    if not get_objective(models[0].objective).stacks:
        raise ValueError(
            f"learn_stacked does not support objective={models[0].objective!r} (it backpropagates through each "
            "seed's own network): train those models one by one with learn()."
        )
    first = models[0]
    for name in ("objective", "batch_size", "policy_data", "device"):
        values = [getattr(model, name) for model in models]
        if any(value != values[0] for value in values):
            raise ValueError(f"learn_stacked: the models differ in `{name}` ({values}); stack seeds of one setting.")
    for model in models:
        # Adam and its subclasses (AdamW) are elementwise: one over stacked parameters is one per seed
        if not isinstance(model.policy.optimizer, th.optim.Adam):
            raise ValueError(
                f"learn_stacked: the policy optimizer must be Adam (the default) or a subclass such as AdamW, got "
                f"{type(model.policy.optimizer).__name__}."
            )
    for model in models[1:]:
        if not _same_architecture(first.policy.mlp, model.policy.mlp):
            raise ValueError("learn_stacked: the models' policy networks differ (net_arch / activation_fn).")
        if first.policy.normalize_observations != model.policy.normalize_observations:
            raise ValueError("learn_stacked: the models differ in `normalize_observations`.")
        if type(first.policy.optimizer) is not type(model.policy.optimizer):
            raise ValueError("learn_stacked: the models' policy optimizers are of different classes.")
        if _optimizer_settings(first) != _optimizer_settings(model):
            raise ValueError(
                f"learn_stacked: the models' optimizer settings differ ({_optimizer_settings(first)} vs "
                f"{_optimizer_settings(model)})."
            )
        if model.lr_schedule(1.0) != first.lr_schedule(1.0) or model.lr_schedule(0.0) != first.lr_schedule(0.0):
            raise ValueError("learn_stacked: the models' learning-rate schedules differ.")
    if get_objective(first.objective).discriminator == "dwbc":
        optimizers = [model.discriminator_optimizer for model in models]
        settings = [_group_settings(optimizer) for optimizer in optimizers]
        if any(type(o) is not type(optimizers[0]) for o in optimizers) or any(x != settings[0] for x in settings):
            raise ValueError("learn_stacked: the models' DWBC discriminator optimizers differ (class or settings).")


def _stacked_layout(tensor: th.Tensor) -> th.Tensor:
    """A Linear weight (out, in) as (in, out), and back; biases unchanged."""
    return tensor.T if tensor.dim() == 2 else tensor


def _same_layout(tensor: th.Tensor) -> th.Tensor:
    return tensor


def _check_same_data(models: list[ADR]) -> None:
    """The stack reads one copy of the data (the first model's), so every model must hold the same D and D*."""
    first = models[0].training_data()
    for model in models[1:]:
        if not model.training_data().same_as(first):
            raise ValueError("learn_stacked: the models were given different data (D or D*); stack seeds of one task.")


def _same_architecture(a: nn.Sequential, b: nn.Sequential) -> bool:
    if len(a) != len(b):
        return False
    for layer_a, layer_b in zip(a, b):
        if type(layer_a) is not type(layer_b):
            return False
        if isinstance(layer_a, nn.Linear) and layer_a.weight.shape != layer_b.weight.shape:
            return False
    return True


def _optimizer_settings(model: ADR) -> dict:
    """Every setting of the policy optimizer's (single) parameter group; ``lr`` follows the schedule."""
    return {key: value for key, value in _group_settings(model.policy.optimizer).items() if key != "lr"}


def _group_settings(optimizer: th.optim.Optimizer) -> dict:
    return {key: value for key, value in optimizer.param_groups[0].items() if key != "params"}


def _same_optimizer(optimizer: th.optim.Optimizer, params: list[th.Tensor]) -> th.optim.Optimizer:
    """An optimizer of ``optimizer``'s class over ``params`` with every one of its settings (checked)."""
    cls = type(optimizer)
    group = {key: value for key, value in optimizer.param_groups[0].items() if key != "params"}
    accepted = inspect.signature(cls).parameters
    new = cls(params, **{key: value for key, value in group.items() if key in accepted})
    built = {key: value for key, value in new.param_groups[0].items() if key != "params"}
    if built != group:  # a setting the constructor does not take, set some other way: refuse rather than drift
        raise ValueError(f"learn_stacked cannot rebuild the policy optimizer {cls.__name__} with settings {group}.")
    return new


class _StackedParameters:
    """Per-model parameter lists as stacked leaf tensors ``(S, ...)``, one optimizer of the models' class over them
    (with their Adam moments, so a resumed run goes on as alone), and the way back into each model."""

    def __init__(
        self,
        per_model_params: list[list[th.Tensor]],
        optimizers: list[th.optim.Optimizer],
        layout: Callable[[th.Tensor], th.Tensor],
    ) -> None:
        self.per_model_params, self.optimizers, self.layout = per_model_params, optimizers, layout
        self.params = [
            th.stack([layout(p[k].detach()) for p in per_model_params]).requires_grad_(True)
            for k in range(len(per_model_params[0]))
        ]
        self.optimizer = _same_optimizer(optimizers[0], self.params)
        self._load_optimizer_state()

    def _load_optimizer_state(self) -> None:
        states = [
            [optimizer.state.get(p, {}) for p in params]
            for optimizer, params in zip(self.optimizers, self.per_model_params)
        ]
        fresh = [not any(state) for state in states]
        if all(fresh):
            return
        if any(fresh):
            raise ValueError("learn_stacked: some models' optimizers have taken steps and others not.")
        for k, param in enumerate(self.params):
            per_model = [state[k] for state in states]
            steps = {float(state["step"]) for state in per_model}
            if len(steps) != 1:
                raise ValueError(f"learn_stacked: the models' optimizers are at different steps ({sorted(steps)}).")
            self.optimizer.state[param] = {
                key: (
                    per_model[0][key].clone() if key == "step" else th.stack([self.layout(s[key]) for s in per_model])
                )
                for key in per_model[0]
            }

    def write_back(self) -> None:
        """Copy the stacked parameters and optimizer state into each model's own (also after an interruption)."""
        with th.no_grad():
            for s, (optimizer, params) in enumerate(zip(self.optimizers, self.per_model_params)):
                for k, param in enumerate(params):
                    param.copy_(self.layout(self.params[k][s]))
                    state = self.optimizer.state.get(self.params[k])
                    if state:
                        optimizer.state[param] = {
                            key: value.clone() if key == "step" else self.layout(value[s]).contiguous()
                            for key, value in state.items()
                        }


class _StackedDWBCDiscriminator:
    """The models' DWBC discriminators, stacked: each seed's discriminator steps on its own policy's batch, one
    step per policy update before the policy's, exactly as ``ADR._dwbc_step`` (the loss summed over seeds gives
    each seed's slice its own gradient). The network's forward is the module's own, vmapped over the stack."""

    def __init__(self, models: list[ADR]) -> None:
        self.module = models[0].discriminator
        self.names = [name for name, _ in self.module.named_parameters()]
        per_model = [list(model.discriminator.parameters()) for model in models]
        self.stack = _StackedParameters(per_model, [model.discriminator_optimizer for model in models], _same_layout)

    def __call__(self, inputs: th.Tensor, log_pi: th.Tensor) -> th.Tensor:
        """``(S, B, obs + act), (S, B, act) -> (S, B)``: every seed's discriminator on its own batch."""
        params = dict(zip(self.names, self.stack.params))
        return th.vmap(lambda p, x, lp: th.func.functional_call(self.module, p, (x, lp)))(params, inputs, log_pi)

    def step(self, inputs: th.Tensor, predicted: th.Tensor, actions: th.Tensor, sums: th.Tensor) -> th.Tensor:
        """One discriminator step per seed (``dwbc_step``, as ``ADR._dwbc_step``); returns the policy loss's
        coefficients; ``sums[:, 1:]`` gather the mean outputs."""
        coefficients, on_demonstrations, on_dataset = dwbc_step(self, self.stack.optimizer, inputs, predicted, actions)
        sums[:, 1] += on_demonstrations
        sums[:, 2] += on_dataset
        return coefficients


class _StackedPolicies:
    """The models' policy MLPs as stacked leaf tensors, one optimizer (the models' class) over them, the way back;
    for DWBC also its discriminators, stacked the same way."""

    def __init__(self, models: list[ADR]) -> None:
        self.models = models
        first = models[0]
        data = first.training_data()
        self.observations, self.actions = data.observations, data.actions
        self.layers = list(first.policy.mlp)  # the activation modules are reused (elementwise, stateless)
        # weights stacked as (S, in, out), transposed once here: the batched matmul's weight gradient then comes
        # out in the parameter's own layout (a transposed view cost a copy of every gradient, 20% of an update)
        self.stack = _StackedParameters(
            [self._policy_parameters(model) for model in models],
            [model.policy.optimizer for model in models],
            _stacked_layout,
        )
        self.params, self.optimizer = self.stack.params, self.stack.optimizer
        policies = [model.policy for model in models]
        self.normalize = first.policy.normalize_observations
        self.obs_mean = th.stack([p.obs_mean for p in policies]).unsqueeze(1)
        self.obs_std = th.stack([p.obs_std for p in policies]).unsqueeze(1)
        self.action_scale = th.stack([p.action_scale for p in policies]).unsqueeze(1)
        self.action_bias = th.stack([p.action_bias for p in policies]).unsqueeze(1)
        dwbc = get_objective(first.objective).discriminator == "dwbc"
        self.discriminator = _StackedDWBCDiscriminator(models) if dwbc else None

    @staticmethod
    def _policy_parameters(model: ADR) -> list[th.Tensor]:
        """The policy's parameters in ``mlp`` order; ADRPolicy has no others (checked)."""
        params = [p for layer in model.policy.mlp if isinstance(layer, nn.Linear) for p in (layer.weight, layer.bias)]
        if len(params) != len(list(model.policy.parameters())):
            raise ValueError("learn_stacked: the policy has parameters outside its MLP; it cannot be stacked.")
        return params

    def write_back(self) -> None:
        """Copy the stacked parameters and optimizer states into each model (also after an interruption)."""
        self.stack.write_back()
        if self.discriminator is not None:
            self.discriminator.stack.write_back()

    # ------------------------------------------------------------------ the hot loop
    def forward(self, obs: th.Tensor) -> th.Tensor:
        """Actions of every policy for its own batch: ``(S, B, obs_dim) -> (S, B, act_dim)``."""
        x = (obs - self.obs_mean) / self.obs_std if self.normalize else obs
        params = iter(self.params)
        for layer in self.layers:
            if isinstance(layer, nn.Linear):
                weight, bias = next(params), next(params)
                x = th.baddbmm(bias.unsqueeze(1), x, weight)  # weight: (S, in, out)
            else:
                x = layer(x)
        return th.tanh(x) * self.action_scale + self.action_bias

    def _unit_scale(self, actions: th.Tensor) -> th.Tensor:
        return (actions - self.action_bias) / self.action_scale

    def _discriminator_inputs(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``(s, a)`` as ``ADR._discriminator_inputs`` gives them, per seed."""
        if self.normalize:
            obs = (obs - self.obs_mean) / self.obs_std
        return th.cat([obs, self._unit_scale(actions)], -1)

    def _sample_indices(self) -> th.Tensor:
        """Each model's batch from its own generator, exactly as ``ADR.learn`` draws it."""
        return th.stack([model.policy_batch_index() for model in self.models])

    def train(self, stop: int, log_interval: int, coefficients: th.Tensor, weights: th.Tensor | None) -> None:
        loss_fn = get_objective(self.models[0].objective).loss
        for model in self.models:
            model.policy.set_training_mode(True)
        n = len(self.models)
        sums = th.zeros(n, 3, device=coefficients.device)
        negative = None if weights is None else (weights < 0).float()
        self._update_learning_rate(stop)
        interval_start, interval_updates = time.time(), 0
        while self.models[0].num_timesteps < stop:
            index = self._sample_indices()
            obs, actions = self.observations[index], self.actions[index]
            predicted = self.forward(obs)
            squared_errors = (predicted - actions).pow(2).sum(-1)
            if self.discriminator is None:
                batch_coefficients = th.gather(coefficients, 1, index)
            else:
                batch_coefficients = self.discriminator.step(
                    self._discriminator_inputs(obs, actions),
                    self._unit_scale(predicted.detach()),
                    self._unit_scale(actions),
                    sums,
                )
            losses = loss_fn(squared_errors, batch_coefficients)
            self.optimizer.zero_grad(set_to_none=True)
            losses.sum().backward()
            self.optimizer.step()
            sums[:, 0] += losses.detach()
            if weights is not None:
                sums[:, 1] += th.gather(weights, 1, index).mean(-1)
                sums[:, 2] += th.gather(negative, 1, index).mean(-1)
            for model in self.models:
                model.count_policy_update()
            interval_updates += 1
            step = self.models[0].num_timesteps
            if step % log_interval == 0 or step == stop:
                self._log(
                    sums / interval_updates, weights is not None, interval_updates / (time.time() - interval_start)
                )
                sums.zero_()
                interval_start, interval_updates = time.time(), 0
                self._update_learning_rate(stop)
        for model in self.models:
            model.policy.set_training_mode(False)

    def _log(self, means: th.Tensor, has_weights: bool, updates_per_s: float) -> None:
        rows = means.tolist()
        for model, row in zip(self.models, rows):
            model.check_policy_loss(row[0], "policy training (stacked)")
        for model, row in zip(self.models, rows):
            model.logger.record("time/stacked_models", len(self.models))
            model.dump_policy_logs(row, has_weights, updates_per_s)
            if self.discriminator is not None:
                model.record_dwbc_statistics(row[1], row[2])

    def _update_learning_rate(self, stop: int) -> None:
        """SB3's schedule, per model (so each logs it), applied to the stacked optimizer."""
        rates = [model.update_policy_learning_rate(stop) for model in self.models]
        if any(rate != rates[0] for rate in rates):
            raise ValueError(f"learn_stacked: the models' learning-rate schedules differ ({rates} at this point).")
        lr = rates[0]
        for group in self.optimizer.param_groups:
            group["lr"] = lr
