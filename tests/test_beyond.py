"""The methods beyond the paper: the anchored objective, BC on D* with its own statistics, ISW-BC and DWBC."""

import numpy as np
import pytest
import torch as th

from sb3_adr import ADR
from sb3_adr.discriminators import (
    DWBC_ALPHA,
    DWBCDiscriminator,
    ISWBCDiscriminator,
    dwbc_coefficients,
    dwbc_discriminator_loss,
    dwbc_log_pi,
    dwbc_step,
)
from sb3_adr.objectives import anchored_weights, get_objective, two_part_loss, weight_statistics
from tests.conftest import SMALL


def make(hopper_ids, **kwargs):
    dataset, demos = hopper_ids
    return ADR("MlpPolicy", "Hopper-v5", dataset=dataset, demonstrations=demos, **{**SMALL, "n_demos": 3, **kwargs})


# ------------------------------------------------------------------------------------------------ anchored
def test_anchored_weights_are_one_on_demonstrations_and_capped_at_beta_on_the_dataset():
    # D^ rows: one more expert-like than D*'s median, one a little less, two far less; then 3 D* rows whose median
    # (2) is neither their mean (4) nor the median over all of D (3), so the reference is told apart
    density_weight = th.tensor([-5.0, 3.0, 30.0, 40.0, 1.0, 2.0, 9.0])
    coefficients = anchored_weights(density_weight, n_suboptimal=4, temperature=1.0, auxiliary_weight=0.5)
    assert coefficients[4:].tolist() == [1.0, 1.0, 1.0]
    assert coefficients[0].item() == pytest.approx(0.5)  # capped: no D^ sample counts more than beta
    scale = density_weight.std().item()
    assert coefficients[1].item() == pytest.approx(0.5 * np.exp(-(3.0 - 2.0) / scale), rel=1e-6)  # D*'s median
    assert coefficients[2].item() == pytest.approx(0.5 * np.exp(-(30.0 - 2.0) / scale), rel=1e-5)
    hotter = anchored_weights(density_weight, 4, temperature=4.0, auxiliary_weight=0.5)
    assert hotter[2] < coefficients[2]  # a higher temperature shuts out the unlike samples faster


def test_two_part_loss_is_the_sum_of_the_two_halves_means():
    errors = th.tensor([1.0, 3.0, 10.0, 20.0])
    coefficients = th.tensor([1.0, 1.0, 0.5, 0.0])
    assert two_part_loss(errors, coefficients).item() == pytest.approx(2.0 + 0.5 * 10.0 / 2)


def test_anchored_without_auxiliary_weight_has_exactly_bc_on_demonstrations_gradient(hopper_ids):
    """beta = 0: the D^ half of every batch contributes nothing, so the step is BC on the D* half."""
    model = make(hopper_ids, objective="anchored", auxiliary_weight=0.0)
    model.learn(1, log_interval=1)
    index = model.policy_batch_index()
    n_sub = model.training_data().n_suboptimal
    assert (index[: model.batch_size] >= n_sub).all() and (index[model.batch_size :] < n_sub).all()
    coefficients, _ = model._policy_phase_inputs()
    assert coefficients[:n_sub].abs().max().item() == 0.0 and (coefficients[n_sub:] == 1).all()
    obs, actions = model.training_data().observations[index], model.training_data().actions[index]

    def gradient(loss_of):
        model.policy.zero_grad(set_to_none=True)
        loss_of((model.policy(obs) - actions).pow(2).sum(-1)).backward()
        return [p.grad.clone() for p in model.policy.parameters()]

    objective = get_objective(model.objective)  # the loss the training loop calls
    anchored = gradient(lambda errors: objective.loss(errors, coefficients[index]))
    bc = gradient(lambda errors: errors[: model.batch_size].mean())
    assert all(th.allclose(a, b, atol=1e-7) for a, b in zip(anchored, bc))


def test_anchored_learns_and_reports_its_weight_statistics(hopper_ids):
    model = make(hopper_ids, objective="anchored", weight_temperature=2.0)
    assert model.weight_statistics() == {}
    model.learn(30, log_interval=10)
    stats = model.weight_statistics()
    assert set(stats) == {
        "weight_mean_on_dataset",
        "weight_mean_on_demonstrations",
        "demonstrations_share",
        "effective_sample_fraction",
    }
    assert 0.5 <= stats["demonstrations_share"] <= 1.0  # D* weighs 1, a D^ sample at most beta = 1
    n_sub = model.training_data().n_suboptimal
    expected = weight_statistics(
        "anchored", anchored_weights(model.density_weights, n_sub, 2.0, 1.0), model.density_weights, n_sub
    )  # the statistics of the coefficients the objective defines, at this model's temperature
    assert stats == pytest.approx(expected)


def test_weight_statistics_are_saved_with_the_model_and_absent_from_older_files(hopper_ids, tmp_path):
    """A loaded model (a benchmark run resumed from its last checkpoint, with no updates left to do) reports the
    statistics of the training that made it; a file saved before they were stored loads with none."""
    import json
    import zipfile

    model = make(hopper_ids, objective="anchored", weight_temperature=2.0)
    model.learn(20, log_interval=10)
    model.save(tmp_path / "anchored")
    assert ADR.load(tmp_path / "anchored").weight_statistics() == model.weight_statistics() != {}
    with zipfile.ZipFile(tmp_path / "anchored.zip") as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    del data["state"]["_weight_statistics"]
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "older.zip", "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    assert ADR.load(tmp_path / "older").weight_statistics() == {}


def test_weight_statistics_of_bc_give_the_row_share_and_all_weight_on_demonstrations(hopper_ids):
    bc_all = make(hopper_ids, objective="unweighted")
    bc_all.learn(2, log_interval=1)
    n_sub, n_exp = bc_all.training_data().n_suboptimal, bc_all.training_data().n_expert
    assert bc_all.weight_statistics()["demonstrations_share"] == pytest.approx(n_exp / (n_sub + n_exp))
    assert bc_all.weight_statistics()["effective_sample_fraction"] == pytest.approx(1.0)
    bc_demos = make(hopper_ids, objective="unweighted", policy_data="demonstrations")
    bc_demos.learn(2, log_interval=1)
    assert bc_demos.weight_statistics()["demonstrations_share"] == pytest.approx(1.0)


def test_weight_statistics_of_upper_bound_treat_every_batch_sample_alike(hopper_ids):
    coefficients = th.ones(10)
    stats = weight_statistics("upper_bound", coefficients, th.arange(10.0), n_suboptimal=8)
    assert stats["demonstrations_share"] == pytest.approx(0.2)
    assert stats["weight_mean_on_dataset"] == pytest.approx(3.5)
    model = make(hopper_ids, objective="upper_bound")  # its coefficients are W; its statistics those of Eq. 11
    model.learn(2, log_interval=1)
    n_sub, n_exp = model.training_data().n_suboptimal, model.training_data().n_expert
    assert model.weight_statistics()["demonstrations_share"] == pytest.approx(n_exp / (n_sub + n_exp))


def test_anchored_refuses_policy_data_demonstrations(hopper_ids):
    with pytest.raises(ValueError, match="policy_data='all'"):
        make(hopper_ids, objective="anchored", policy_data="demonstrations")


@pytest.mark.parametrize("bad", [-1.0, True, "1"])
def test_auxiliary_weight_must_be_a_number_at_least_zero(hopper_ids, bad):
    with pytest.raises(ValueError, match="auxiliary_weight"):
        make(hopper_ids, objective="anchored", auxiliary_weight=bad)


# ------------------------------------------------------------------------------------ observation statistics
def test_bc_on_demonstrations_can_normalise_with_their_own_statistics(hopper_ids, tmp_path):
    own = make(
        hopper_ids, objective="unweighted", policy_data="demonstrations", observation_statistics="demonstrations"
    )
    shared = make(hopper_ids, objective="unweighted", policy_data="demonstrations")
    expert_obs = own._data["expert"].observations
    assert np.allclose(own.policy.obs_mean.numpy(), expert_obs.mean(0), atol=1e-5)
    assert np.allclose(own.policy.obs_std.numpy(), np.maximum(expert_obs.std(0), 1e-3), rtol=1e-4)
    assert not np.allclose(shared.policy.obs_mean.numpy(), expert_obs.mean(0), atol=1e-3)
    # the estimators keep D's statistics either way
    assert th.equal(own.expert_density.obs_mean, shared.expert_density.obs_mean)
    own.learn(5, log_interval=5)
    own.save(tmp_path / "own")
    loaded = ADR.load(tmp_path / "own")
    assert loaded.observation_statistics == "demonstrations"
    assert th.equal(loaded.policy.obs_mean, own.policy.obs_mean)


def test_observation_statistics_rejects_unknown_values(hopper_ids):
    with pytest.raises(ValueError, match="observation_statistics"):
        make(hopper_ids, observation_statistics="expert")


# ------------------------------------------------------------------------------------------------ ISW-BC
def test_iswbc_discriminator_weighs_demonstrations_above_the_random_dataset(hopper_ids, tmp_path):
    model = make(hopper_ids, objective="iswbc", density_steps=300)
    model.learn(20, log_interval=10)
    assert model.discriminator_trained and not model.density_trained  # no density estimators are trained
    coefficients, _ = model._policy_phase_inputs()
    n_sub = model.training_data().n_suboptimal
    assert coefficients[n_sub:].mean() > 2 * coefficients[:n_sub].mean()
    stats = model.weight_statistics()
    assert stats["demonstrations_share"] > model.training_data().n_expert / (n_sub + model.training_data().n_expert)
    model.save(tmp_path / "iswbc")
    loaded = ADR.load(tmp_path / "iswbc")
    assert loaded.discriminator_trained
    for a, b in zip(model.discriminator.parameters(), loaded.discriminator.parameters()):
        assert th.equal(a, b)


def test_iswbc_loss_adds_a_unit_gradient_penalty_to_the_logistic_loss():
    """A discriminator with every weight 0 has logit 0 everywhere (c = 1/2) and no input gradient: its loss is
    the logistic loss of both halves, 2 log 2, plus the penalty (0 - 1)^2 at weight 1."""
    discriminator = ISWBCDiscriminator(obs_dim=3, act_dim=2)
    with th.no_grad():
        for parameter in discriminator.parameters():
            parameter.zero_()
    loss = discriminator.loss(th.randn(6, 5), th.randn(10, 5), generator=None)
    assert loss.item() == pytest.approx(2 * np.log(2) + 1.0, rel=1e-6)


def test_set_parameters_from_a_file_brings_the_trained_discriminator(hopper_ids, tmp_path):
    trained = make(hopper_ids, objective="iswbc", density_steps=30)
    trained.learn(5, log_interval=5)
    trained.save(tmp_path / "iswbc")
    fresh = make(hopper_ids, objective="iswbc", density_steps=10**9)  # pretraining again would never end
    fresh.set_parameters(str(tmp_path / "iswbc.zip"))
    assert fresh.discriminator_trained
    for a, b in zip(trained.discriminator.parameters(), fresh.discriminator.parameters()):
        assert th.equal(a, b)  # the trained weights came with the flag
    fresh.learn(5, log_interval=5)


def test_iswbc_pretrain_is_refused_for_other_objectives(hopper_ids):
    with pytest.raises(RuntimeError, match="iswbc"):
        make(hopper_ids, objective="anchored").pretrain_discriminator()


# ------------------------------------------------------------------------------------------------ DWBC
def test_dwbc_coefficients_follow_its_policy_loss():
    expert_d = th.tensor([0.5, 0.9])
    dataset_d = th.tensor([0.4, 0.75, 0.5])
    coefficients = dwbc_coefficients(expert_d, dataset_d)
    # alpha - (eta / (d (1 - d)) + 1) on D*; 1 / (1 - d) - 1 on D^ where d >= 0.5, else 0
    assert coefficients[0].item() == pytest.approx(DWBC_ALPHA - (0.5 / 0.25 + 1))
    assert coefficients[1].item() == pytest.approx(DWBC_ALPHA - (0.5 / 0.09 + 1), rel=1e-5)
    assert coefficients[2].item() == 0.0
    assert coefficients[3].item() == pytest.approx(3.0)
    assert coefficients[4].item() == pytest.approx(1.0)  # d = 1/2 is in: 1(d >= 1/2)


def test_dwbc_discriminator_loss_is_positive_unlabeled():
    expert_d, dataset_d = th.tensor([0.8, 0.6]), th.tensor([0.3, 0.1])
    expected = np.mean([-np.log(d) + np.log(1 - d) for d in (0.8, 0.6)]) - np.mean(np.log([0.7, 0.9])) / 0.5
    assert dwbc_discriminator_loss(expert_d, dataset_d).item() == pytest.approx(expected, rel=1e-6)


def test_dwbc_discriminator_outputs_are_clipped_to_its_released_range():
    discriminator = DWBCDiscriminator(obs_dim=3, act_dim=2)
    inputs, log_pi = th.randn(4, 5), th.randn(4, 2)
    for bias, expected in ((100.0, 0.9), (-100.0, 0.1)):
        with th.no_grad():
            discriminator.out.bias.fill_(bias)
        assert th.allclose(discriminator(inputs, log_pi), th.full((4,), expected))


def test_dwbc_step_returns_the_coefficients_of_the_outputs_before_its_step():
    th.manual_seed(0)
    discriminator = DWBCDiscriminator(obs_dim=3, act_dim=2)
    optimizer = th.optim.Adam(discriminator.parameters(), lr=1e-1)
    inputs, predicted, actions = th.randn(8, 5), th.rand(8, 2) * 2 - 1, th.rand(8, 2) * 2 - 1
    with th.no_grad():
        before = discriminator(inputs, dwbc_log_pi(predicted, actions))
    coefficients, on_expert, on_dataset = dwbc_step(discriminator, optimizer, inputs, predicted, actions)
    assert th.equal(coefficients, dwbc_coefficients(before[:4], before[4:]))
    assert on_expert.item() == pytest.approx(before[:4].mean().item())
    assert on_dataset.item() == pytest.approx(before[4:].mean().item())
    with th.no_grad():
        after = discriminator(inputs, dwbc_log_pi(predicted, actions))
    assert not th.allclose(after, before)  # the step moved it: coefficients from after would differ


def test_dwbc_trains_its_discriminator_with_the_policy_and_saves_it(hopper_ids, tmp_path):
    model = make(hopper_ids, objective="dwbc")
    before = [p.clone() for p in model.discriminator.parameters()]
    model.learn(40, log_interval=20)
    assert not model.density_trained
    assert any(not th.equal(a, b) for a, b in zip(before, model.discriminator.parameters()))
    stats = model.weight_statistics()
    assert set(stats) == {"discriminator_mean_on_demonstrations", "discriminator_mean_on_dataset"}
    model.save(tmp_path / "dwbc")
    loaded = ADR.load(tmp_path / "dwbc")
    assert loaded.weight_statistics() == stats  # saved with the model
    obs = model.training_data().observations[:5].numpy()
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert loaded.discriminator_optimizer.state_dict()["state"]  # Adam's moments came back too


def test_dwbc_seeds_whose_discriminator_optimizers_differ_are_not_stacked(hopper_ids):
    """DWBC's seeds stack with their discriminators (tests/test_stacked.py), but only under one optimizer setting."""
    from sb3_adr.stacked import learn_stacked

    models = [make(hopper_ids, objective="dwbc"), make(hopper_ids, objective="dwbc", seed=1)]
    models[1].discriminator_optimizer.param_groups[0]["lr"] = 1e-3
    with pytest.raises(ValueError, match="DWBC discriminator optimizers differ"):
        learn_stacked(models, 5)
    assert [model.num_timesteps for model in models] == [0, 0]


# ------------------------------------------------------------------------------------------------ weight table
def test_the_weight_table_has_no_coefficients_for_upper_bound_and_none_on_d_hat_for_bc_on_demonstrations(hopper_ids):
    """Eq. 11 scales a batch by its mean weight (no per-sample coefficient); BC on D* never samples D^."""
    upper_bound = make(hopper_ids, objective="upper_bound")
    upper_bound.learn(2, log_interval=1)
    assert np.isnan(upper_bound.weight_table()["coefficient"]).all()
    bc_demos = make(hopper_ids, objective="unweighted", policy_data="demonstrations")
    bc_demos.learn(2, log_interval=1)
    table, n_sub = bc_demos.weight_table(), bc_demos.training_data().n_suboptimal
    assert (table["coefficient"][:n_sub] == 0).all() and (table["coefficient"][n_sub:] == 1).all()


@pytest.mark.parametrize("objective", ["anchored", "unweighted", "dwbc"])
def test_the_weight_table_has_every_transition_of_d_with_its_episode_and_weights(hopper_ids, objective):
    import minari

    model = make(hopper_ids, objective=objective)
    model.learn(5, log_interval=5)
    table = model.weight_table()
    data = model.training_data()
    assert all(len(column) == len(data) for column in table.values())
    assert list(np.unique(table["source"][: data.n_suboptimal])) == ["dataset"]
    demos = minari.load_dataset(hopper_ids[1])
    returns = {episode.id: float(np.sum(episode.rewards)) for episode in demos.iterate_episodes()}
    best = sorted(returns, key=returns.get, reverse=True)[:3]
    expert_rows = table["source"] == "demonstrations"
    assert set(table["episode_id"][expert_rows]) == set(best)  # D* = the 3 best episodes, by their ids
    np.testing.assert_allclose(
        table["episode_return"][expert_rows], [returns[i] for i in table["episode_id"][expert_rows]]
    )
    dataset = minari.load_dataset(hopper_ids[0])
    dataset_returns = {episode.id: float(np.sum(episode.rewards)) for episode in dataset.iterate_episodes()}
    np.testing.assert_allclose(
        table["episode_return"][~expert_rows], [dataset_returns[i] for i in table["episode_id"][~expert_rows]]
    )
    steps = table["step"][: data.n_suboptimal]
    assert steps[0] == 0 and (np.diff(steps)[np.diff(table["episode_id"][: data.n_suboptimal]) == 0] == 1).all()
    if objective == "anchored":
        np.testing.assert_allclose(table["density_weight"], model.density_weights.numpy())
        assert (table["coefficient"][expert_rows] == 1).all() and table["coefficient"][~expert_rows].max() <= 1
        np.testing.assert_allclose(table["coefficient"], model._policy_phase_inputs()[0].numpy())
    elif objective == "unweighted":
        assert np.isnan(table["density_weight"]).all() and (table["coefficient"] == 1).all()
    else:
        assert np.isnan(table["coefficient"]).all()  # DWBC's coefficients change with every batch
