"""Objectives: the paper's formulas, and which way each one moves the policy (the sign analysis)."""

import numpy as np
import pytest
import torch as th

from sb3_adr.objectives import (
    check_objective,
    density_ratio_weights,
    effective_sample_fraction,
    sample_coefficients,
    upper_bound_loss,
    weighted_loss,
)


def test_upper_bound_is_batch_mean_weight_times_batch_mean_error():
    errors, weights = th.tensor([1.0, 2.0, 3.0]), th.tensor([2.0, -1.0, 0.5])
    assert upper_bound_loss(errors, weights).item() == pytest.approx((1.5 / 3) * 2.0)


def test_weighted_is_mean_of_products():
    errors, weights = th.tensor([1.0, 2.0, 3.0]), th.tensor([2.0, -1.0, 0.5])
    assert weighted_loss(errors, weights).item() == pytest.approx((2.0 - 2.0 + 1.5) / 3)


def _error_after_one_step(loss_fn, weights):
    """One gradient step on per-sample predictions; returns each sample's new squared error."""
    prediction = th.zeros(len(weights), requires_grad=True)
    target = th.ones(len(weights))
    loss = loss_fn((prediction - target).pow(2), weights)
    loss.backward()
    with th.no_grad():
        return (prediction - 0.1 * prediction.grad - target).pow(2)


def test_weighted_descends_on_positive_weights_and_ascends_on_negative_ones():
    new_errors = _error_after_one_step(weighted_loss, th.tensor([2.0, -2.0]))
    assert new_errors[0] < 1.0, "W > 0 (explained better by the sub-optimal density): error shrinks"
    assert new_errors[1] > 1.0, "W < 0 (expert-like sample): the literal Eq. 9 pushes the policy away"


@pytest.mark.parametrize("batch_mean_weight, shrinks", [(1.0, True), (-1.0, False)])
def test_upper_bound_direction_follows_the_sign_of_the_batch_mean(batch_mean_weight, shrinks):
    weights = th.tensor([batch_mean_weight + 3.0, batch_mean_weight - 3.0])
    new_errors = _error_after_one_step(upper_bound_loss, weights)
    assert bool((new_errors < 1.0).all()) is shrinks


def test_density_ratio_always_descends_and_favours_expert_like_samples():
    density_weight = th.tensor([-5.0, 0.0, 5.0])  # expert-like, neutral, sub-optimal-like
    weights = density_ratio_weights(density_weight)
    assert weights.mean().item() == pytest.approx(1.0)
    assert (weights > 0).all() and weights[0] > weights[1] > weights[2]
    new_errors = _error_after_one_step(weighted_loss, weights)
    assert (new_errors < 1.0).all()


def test_density_ratio_caps_weights_without_overflow():
    weights = density_ratio_weights(th.tensor([-1e6, 0.0, 1e6]), temperature=1e6, max_weight=100.0)
    assert th.isfinite(weights).all()
    assert weights[0] / weights[1] == pytest.approx(100.0, rel=1e-4)


def test_density_ratio_temperature_is_in_units_of_the_spread_of_w():
    density_weight = th.tensor([-3.0, -1.0, 0.5, 4.0])
    np.testing.assert_allclose(
        density_ratio_weights(density_weight), density_ratio_weights(density_weight * 50.0), rtol=1e-5
    )
    assert effective_sample_fraction(th.ones(10)) == pytest.approx(1.0)
    assert effective_sample_fraction(th.tensor([1.0, 0.0, 0.0, 0.0])) == pytest.approx(0.25)


def test_coefficients_per_objective():
    density_weight = th.tensor([-1.0, 2.0])
    assert th.equal(sample_coefficients("upper_bound", density_weight, 2, 1.0, 100.0), density_weight)
    assert th.equal(sample_coefficients("weighted", density_weight, 2, 1.0, 100.0), density_weight)
    assert th.equal(sample_coefficients("unweighted", None, 2, 1.0, 100.0), th.ones(2))


def test_unknown_objective_is_refused():
    with pytest.raises(ValueError, match="objective"):
        check_objective("weighted_bc")
