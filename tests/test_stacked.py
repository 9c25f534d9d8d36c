"""learn_stacked: several seeds' policies trained as one batched model follow their separate runs."""

import numpy as np
import pytest
import torch as th

from sb3_adr import ADR
from sb3_adr.objectives import get_objective
from sb3_adr.stacked import learn_stacked
from tests.conftest import SMALL

SEEDS = (0, 2, 4)


def make(hopper_ids, seed, **kwargs):
    dataset, demos = hopper_ids
    options = {**SMALL, "n_demos": 3, "seed": seed, **kwargs}
    model = ADR("MlpPolicy", "Hopper-v5", dataset=dataset, demonstrations=demos, **options)
    if get_objective(model.objective).needs_density:
        model.pretrain_density()
    return model


def max_parameter_difference(a: ADR, b: ADR) -> float:
    return max((p - q).abs().max().item() for p, q in zip(a.policy.parameters(), b.policy.parameters()))


@pytest.mark.parametrize(
    "objective", ["upper_bound", "weighted", "density_ratio", "unweighted", "anchored", "iswbc", "dwbc"]
)
def test_stacked_training_follows_separate_runs(hopper_ids, objective):
    separate = [make(hopper_ids, seed, objective=objective) for seed in SEEDS]
    stacked = [make(hopper_ids, seed, objective=objective) for seed in SEEDS]
    for model in separate:
        model.learn(60, log_interval=30)
    learn_stacked(stacked, 60, log_interval=30)
    for a, b in zip(separate, stacked):
        assert b.num_timesteps == a.num_timesteps == 60 and b._n_updates == 60
        # the same batches: each model drew from its own generator exactly as learn() does
        assert th.equal(a._generator.get_state(), b._generator.get_state())
        assert max_parameter_difference(a, b) < 1e-4  # floating-point rounding of batched vs plain matmuls
    # the seeds really are different runs, not copies of one
    assert max_parameter_difference(stacked[0], stacked[1]) > 1e-3


def test_each_stacked_model_logs_its_own_losses(hopper_ids, tmp_path):
    """Every model's logger gets its own seed's mean loss (as when it trains alone) and the stack's size."""
    import csv

    from stable_baselines3.common.logger import configure

    def logged(models, folder):
        for index, model in enumerate(models):
            model.set_logger(configure(str(tmp_path / folder / str(index)), ["csv"]))
        return models

    def losses(folder, index):
        with open(tmp_path / folder / str(index) / "progress.csv") as file:
            return list(csv.DictReader(file))

    separate = logged([make(hopper_ids, seed, objective="anchored") for seed in SEEDS[:2]], "separate")
    stacked = logged([make(hopper_ids, seed, objective="anchored") for seed in SEEDS[:2]], "stacked")
    for model in separate:
        model.learn(20, log_interval=10)
    learn_stacked(stacked, 20, log_interval=10)
    for model in separate + stacked:
        model.logger.close()
    for index in range(2):
        alone, together = losses("separate", index), losses("stacked", index)
        assert [float(row["train/policy_loss"]) for row in together] == pytest.approx(
            [float(row["train/policy_loss"]) for row in alone], rel=1e-4
        )
        assert {row["time/stacked_models"] for row in together} == {"2"}
    assert losses("stacked", 0)[-1]["train/policy_loss"] != losses("stacked", 1)[-1]["train/policy_loss"]


def max_discriminator_difference(a: ADR, b: ADR) -> float:
    return max((p - q).abs().max().item() for p, q in zip(a.discriminator.parameters(), b.discriminator.parameters()))


def test_stacked_dwbc_discriminators_follow_their_separate_runs_and_continue_alone(hopper_ids):
    """DWBC's discriminators train with the policies: stacked, each seed's takes the steps it takes alone, its
    statistics are its own, and its Adam moments come back so that it goes on alone as if never stacked."""
    separate = [make(hopper_ids, seed, objective="dwbc") for seed in SEEDS[:2]]
    stacked = [make(hopper_ids, seed, objective="dwbc") for seed in SEEDS[:2]]
    for model in separate:
        model.learn(80, log_interval=20)
    learn_stacked(stacked, 40, log_interval=40)
    for model in stacked:
        model.learn(20, log_interval=20, reset_num_timesteps=False)
    learn_stacked(stacked, 20, log_interval=20, reset_num_timesteps=False)  # a stack resumed from alone
    for a, b in zip(separate, stacked):
        assert a.num_timesteps == b.num_timesteps == 80
        assert max_discriminator_difference(a, b) < 1e-4
        assert max_parameter_difference(a, b) < 1e-4
        statistics_a, statistics_b = a.weight_statistics(), b.weight_statistics()  # the last 20 updates'
        assert (
            set(statistics_a)
            == set(statistics_b)
            == {
                "discriminator_mean_on_demonstrations",
                "discriminator_mean_on_dataset",
            }
        )
        assert all(abs(statistics_a[k] - statistics_b[k]) < 1e-4 for k in statistics_a)
    assert max_discriminator_difference(stacked[0], stacked[1]) > 1e-3


def linear_schedule(progress_remaining: float) -> float:
    return 1e-3 * progress_remaining


@pytest.mark.parametrize(
    "settings",
    [
        {"learning_rate": linear_schedule},
        {"policy_kwargs": {"optimizer_kwargs": {"weight_decay": 1e-3, "amsgrad": True, "fused": False}}},
        {"policy_kwargs": {"optimizer_class": th.optim.AdamW}},
        {"objective": "unweighted", "policy_data": "demonstrations"},
    ],
    ids=["lr-schedule", "weight-decay-amsgrad-unfused", "adamw", "bc-on-demonstrations"],
)
def test_stacked_training_follows_separate_runs_with_other_settings(hopper_ids, settings):
    separate = [make(hopper_ids, seed, **settings) for seed in SEEDS[:2]]
    stacked = [make(hopper_ids, seed, **settings) for seed in SEEDS[:2]]
    for model in separate:
        model.learn(60, log_interval=20)  # the schedule is re-read every log interval
    learn_stacked(stacked, 60, log_interval=20)
    for a, b in zip(separate, stacked):
        assert a.policy.optimizer.param_groups[0]["lr"] == b.policy.optimizer.param_groups[0]["lr"]
        assert max_parameter_difference(a, b) < 1e-4


def test_optimizer_state_is_written_back_so_training_continues_alone(hopper_ids):
    separate = make(hopper_ids, 0)
    separate.learn(80, log_interval=40)
    stacked = [make(hopper_ids, 0), make(hopper_ids, 2)]
    learn_stacked(stacked, 40, log_interval=40)
    stacked[0].learn(40, log_interval=40, reset_num_timesteps=False)  # Adam moments came back from the stack
    assert stacked[0].num_timesteps == 80
    assert max_parameter_difference(separate, stacked[0]) < 1e-4
    # and a model trained alone joins a stack with its own Adam moments: it goes on as it would alone
    learn_stacked([stacked[0], separate], 20, reset_num_timesteps=False)
    alone_copy_of_separate = make(hopper_ids, 0)
    alone_copy_of_separate.learn(100, log_interval=40)
    assert separate.num_timesteps == stacked[0].num_timesteps == 100
    assert max_parameter_difference(separate, alone_copy_of_separate) < 1e-4


def test_stacked_runs_match_separate_runs_statistically(hopper_ids):
    """Longer runs, where rounding differences have had time to grow: the training losses agree."""
    seeds = (0, 2, 4, 6)
    separate = [make(hopper_ids, seed, objective="unweighted") for seed in seeds]
    stacked = [make(hopper_ids, seed, objective="unweighted") for seed in seeds]
    for model in separate:
        model.learn(800, log_interval=800)
    learn_stacked(stacked, 800, log_interval=800)

    def final_losses(models):
        losses = []
        for model in models:
            obs, actions = model.training_data().observations, model.training_data().actions
            with th.no_grad():
                losses.append(float((model.policy(obs) - actions).pow(2).sum(-1).mean()))
        return np.array(losses)

    a, b = final_losses(separate), final_losses(stacked)
    assert np.all(np.abs(a - b) <= 0.02 * a)
    # and training did something (D^ holds random actions, so the loss cannot fall far below its variance)
    untrained = final_losses([make(hopper_ids, seed, objective="unweighted") for seed in seeds])
    assert np.all(b < 0.95 * untrained)


def test_a_stacked_model_predicts_and_saves_on_its_own(hopper_ids, tmp_path):
    models = [make(hopper_ids, seed) for seed in SEEDS[:2]]
    before = [p.clone() for p in models[1].policy.parameters()]
    learn_stacked(models, 30)
    assert all(not th.equal(a, b) for a, b in zip(before, models[1].policy.parameters()))  # trained, written back
    models[1].save(tmp_path / "seed2")
    loaded = ADR.load(tmp_path / "seed2")
    obs = models[1].training_data().observations[:5].numpy()
    np.testing.assert_allclose(loaded.predict(obs)[0], models[1].predict(obs)[0])


@pytest.mark.parametrize(
    "change, message",
    [
        ({"objective": "weighted"}, "objective"),
        ({"batch_size": 32}, "batch_size"),
        ({"policy_kwargs": {"net_arch": [64, 64]}}, "policy networks differ"),
        ({"learning_rate": 1e-3}, "learning-rate schedules"),
        ({"objective": "unweighted", "policy_data": "demonstrations"}, "policy_data"),
        ({"normalize_observations": False}, "normalize_observations"),
        ({"policy_kwargs": {"optimizer_kwargs": {"eps": 1e-5}}}, "optimizer settings differ"),
        ({"policy_kwargs": {"optimizer_class": th.optim.AdamW}}, "different classes"),
    ],
)
def test_incompatible_models_are_refused_with_the_setting_named(hopper_ids, change, message):
    first = {"objective": "unweighted"} if change.get("policy_data") else {}
    models = [make(hopper_ids, 0, **first), make(hopper_ids, 2, **change)]
    with pytest.raises(ValueError, match=message):
        learn_stacked(models, 10)


def test_other_optimizers_and_schedules_of_another_shape_are_refused(hopper_ids):
    sgd = make(hopper_ids, 0, policy_kwargs={"optimizer_class": th.optim.SGD})
    with pytest.raises(ValueError, match="must be Adam"):
        learn_stacked([sgd], 10)
    # the same learning rate at the start and the end, not in between
    curved = make(hopper_ids, 2, learning_rate=lambda progress: 1e-3 * progress**2)
    with pytest.raises(ValueError, match="learning-rate schedules differ"):
        learn_stacked([make(hopper_ids, 0, learning_rate=linear_schedule), curved], 40, log_interval=20)


def test_max_expert_density_and_other_data_are_refused(hopper_ids):
    with pytest.raises(ValueError, match="max_expert_density"):
        learn_stacked([make(hopper_ids, 0, objective="max_expert_density")], 10)
    dataset, demos = hopper_ids
    other = ADR("MlpPolicy", "Hopper-v5", dataset=dataset, demonstrations=demos, **{**SMALL, "n_demos": 2})
    with pytest.raises(ValueError, match="different data"):
        learn_stacked([make(hopper_ids, 0), other], 10)
    with pytest.raises(ValueError, match="at least one"):
        learn_stacked([], 10)
    model = make(hopper_ids, 0)
    with pytest.raises(ValueError, match="passed twice"):
        learn_stacked([model, model], 10)
    with pytest.raises(ValueError, match="log_interval"):
        learn_stacked([model], 10, log_interval=0)


def test_models_at_different_update_counts_are_refused(hopper_ids):
    ahead, behind = make(hopper_ids, 0), make(hopper_ids, 2)
    ahead.learn(10)
    with pytest.raises(ValueError, match="different update counts"):
        learn_stacked([ahead, behind], 10, reset_num_timesteps=False)
    # counted alike, but only one optimizer has stepped (its counter set by hand): refused, nothing trained
    behind.num_timesteps = ahead.num_timesteps
    with pytest.raises(ValueError, match="taken steps and others not"):
        learn_stacked([ahead, behind], 10, reset_num_timesteps=False)


def test_ctrl_c_leaves_each_model_with_the_updates_done_so_far(hopper_ids, monkeypatch, tmp_path):
    from sb3_adr import stacked

    models = [make(hopper_ids, seed) for seed in SEEDS[:2]]
    before = [p.clone() for p in models[0].policy.parameters()]
    calls = []
    original = stacked._StackedPolicies._sample_indices

    def interrupt_on_the_sixth_batch(self):
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(stacked._StackedPolicies, "_sample_indices", interrupt_on_the_sixth_batch)
    with pytest.raises(KeyboardInterrupt):
        learn_stacked(models, 100)
    assert [model.num_timesteps for model in models] == [5, 5]
    assert any(not th.equal(a, b) for a, b in zip(before, models[0].policy.parameters()))  # written back
    models[0].save(tmp_path / "interrupted")
    assert ADR.load(tmp_path / "interrupted").num_timesteps == 5
