"""Reward-free selection: the state-distance criterion, and proof that it never reads a reward."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_adr import ADR
from sb3_adr.selection import (
    rollout_state_distance,
    rollout_states,
    select_by_state_distance,
    select_model,
    select_per_task,
)
from tests.conftest import SMALL


def test_distance_is_zero_for_the_same_states_and_grows_with_a_shift():
    rng = np.random.default_rng(0)
    demo = rng.standard_normal((500, 4))
    assert rollout_state_distance(demo, demo) == pytest.approx(0.0, abs=1e-12)
    near = rollout_state_distance(demo + 0.1, demo)
    far = rollout_state_distance(demo + 1.0, demo)
    assert 0 < near < far


def test_distance_does_not_depend_on_the_units_of_a_dimension():
    rng = np.random.default_rng(1)
    demo, rollout = rng.standard_normal((400, 3)), rng.standard_normal((300, 3)) + 0.5
    scale = np.array([1.0, 1000.0, 0.1])
    assert rollout_state_distance(rollout * scale, demo * scale) == pytest.approx(rollout_state_distance(rollout, demo))


def test_every_candidate_is_projected_on_the_same_directions_whatever_its_rollouts_length():
    rng = np.random.default_rng(2)
    demo = rng.standard_normal((6000, 3))
    short, long = demo[:3000] + 0.5, np.concatenate([demo[:3000], demo[:3000]]) + 0.5
    # the long rollout repeats the short one: same distribution, so the same distance (up to subsampling)
    assert rollout_state_distance(long, demo) == pytest.approx(rollout_state_distance(short, demo), rel=0.03)


def test_distance_refuses_states_of_other_dimensions():
    with pytest.raises(ValueError, match="same env"):
        rollout_state_distance(np.zeros((5, 3)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="rollout_states"):
        rollout_state_distance(np.zeros(5), np.zeros((5, 1)))


def test_selection_takes_the_smallest_mean_distance_and_the_first_on_ties():
    assert select_by_state_distance({"bc": [1.0, 2.0], "anchored": [1.5, 1.5], "other": 4.0}) == "bc"
    assert select_by_state_distance({"bc": 1.0, "anchored": 0.5}) == "anchored"
    assert select_by_state_distance({"bc": 1.0, "anchored": float("nan")}) == "bc"
    assert select_by_state_distance({"bc": float("nan"), "anchored": 1.0}) == "anchored"  # a NaN is never chosen
    with pytest.raises(ValueError, match="finite"):
        select_by_state_distance({"bc": float("nan")})
    with pytest.raises(ValueError):
        select_by_state_distance({})


def test_selection_per_task_chooses_one_candidate_per_task_from_all_its_seeds():
    distances = {
        "hopper": {"bc_demos": [1.0, 1.0], "anchored_t1": [0.5, 1.4]},  # 0.95 < 1.0
        "walker": {"bc_demos": [1.0, 2.0], "anchored_t1": [1.5, 1.5]},  # a tie goes to BC
    }
    assert select_per_task(distances) == {"hopper": "anchored_t1", "walker": "bc_demos"}


class _Untouchable:
    """A reward that raises on any use: arithmetic, comparison, conversion, truth."""

    def _refuse(self, *args, **kwargs):
        raise AssertionError("the selection read a reward")

    __float__ = __int__ = __bool__ = __add__ = __radd__ = __mul__ = __rmul__ = __sub__ = __rsub__ = _refuse
    __lt__ = __le__ = __gt__ = __ge__ = __eq__ = __ne__ = __array__ = __index__ = _refuse
    __hash__ = None


class _PoisonedRewards(gym.Wrapper):
    def step(self, action):
        observation, _, terminated, truncated, info = self.env.step(action)
        return observation, _Untouchable(), terminated, truncated, info


def test_selection_never_reads_a_reward(hopper_ids):
    dataset, demos = hopper_ids
    models = {
        name: ADR("MlpPolicy", "Hopper-v5", dataset=dataset, demonstrations=demos, n_demos=3, **SMALL, **kwargs)
        for name, kwargs in {
            "bc_demos": {"objective": "unweighted", "policy_data": "demonstrations"},
            "anchored": {"objective": "anchored"},
        }.items()
    }
    for model in models.values():
        model.learn(10, log_interval=10)
    env = _PoisonedRewards(gym.make("Hopper-v5", max_episode_steps=30))
    chosen, distances = select_model(models, env, n_episodes=2)
    assert set(distances) == set(models) and chosen == min(distances, key=distances.get)
    assert all(np.isfinite(value) and value >= 0 for value in distances.values())
    with pytest.raises(AssertionError, match="read a reward"):
        float(_Untouchable())  # the poison works: a criterion that summed rewards would have failed above


def test_rollout_states_are_the_deterministic_episodes_from_the_given_reset_seeds(hopper_ids):
    dataset, demos = hopper_ids
    model = ADR("MlpPolicy", "Hopper-v5", dataset=dataset, demonstrations=demos, n_demos=3, objective="unweighted",
                policy_data="demonstrations", **SMALL)  # fmt: skip
    model.learn(5, log_interval=5)
    env = gym.make("Hopper-v5", max_episode_steps=20)
    states = rollout_states(model, env, n_episodes=2, seed=7)
    assert len(states) == 40 and np.array_equal(states, rollout_states(model, env, n_episodes=2, seed=7))
    np.testing.assert_array_equal(states[0], env.reset(seed=7)[0])  # episode 0 starts from reset(seed)
    np.testing.assert_array_equal(states[20], env.reset(seed=8)[0])  # episode 1 from reset(seed + 1)
    assert not np.array_equal(states, rollout_states(model, env, n_episodes=2, seed=9))
