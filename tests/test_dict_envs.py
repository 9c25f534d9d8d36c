"""Nested Dict observations (FrankaKitchen-v1) and Adroit (AdroitHandDoor-v1): the whole pipeline."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adr import ADR
from sb3_adr.data import flatten_batch
from sb3_adr.envs import make_env
from sb3_adr.evaluation import success_rate
from tests.conftest import SMALL


@pytest.fixture(scope="module")
def kitchen_model(kitchen_id):
    model = ADR("MlpPolicy", "FrankaKitchen-v1", dataset=kitchen_id, demonstrations=kitchen_id, n_demos=1, **SMALL)
    model.learn(20)
    return model


def test_kitchen_dict_observations_are_flattened_the_gymnasium_way(kitchen_model):
    env = make_env("FrankaKitchen-v1")
    obs, _ = env.reset(seed=0)
    assert isinstance(obs["achieved_goal"], dict), "FrankaKitchen observations are nested Dicts"
    flat = gym.spaces.flatten(env.observation_space, obs)
    assert kitchen_model.observation_space.shape == flat.shape
    action_from_dict, _ = kitchen_model.predict(obs, deterministic=True)
    action_from_flat, _ = kitchen_model.predict(flat, deterministic=True)
    np.testing.assert_allclose(action_from_dict, action_from_flat, rtol=1e-5, atol=1e-6)
    assert action_from_dict.shape == env.action_space.shape


def test_kitchen_batched_dict_predict(kitchen_model):
    env = make_env("FrankaKitchen-v1")
    first, _ = env.reset(seed=0)
    second, *_ = env.step(env.action_space.sample())

    def stack(a, b):
        return {k: stack(a[k], b[k]) for k in a} if isinstance(a, dict) else np.stack([a, b])

    actions, _ = kitchen_model.predict(stack(first, second), deterministic=True)
    assert actions.shape == (2, *env.action_space.shape)
    np.testing.assert_allclose(actions[0], kitchen_model.predict(first)[0], rtol=1e-5, atol=1e-6)
    flat = flatten_batch(env.observation_space, stack(first, second))
    np.testing.assert_allclose(actions, kitchen_model.predict(flat)[0], rtol=1e-5, atol=1e-6)


def test_kitchen_evaluates_on_a_flattened_env_and_survives_save_load(kitchen_model, tmp_path):
    env = gym.wrappers.FlattenObservation(make_env("FrankaKitchen-v1", max_episode_steps=20))
    reward, _ = evaluate_policy(kitchen_model, env, n_eval_episodes=1)
    assert np.isfinite(reward)
    kitchen_model.save(tmp_path / "kitchen")
    loaded = ADR.load(tmp_path / "kitchen")
    obs, _ = make_env("FrankaKitchen-v1").reset(seed=1)
    np.testing.assert_allclose(loaded.predict(obs)[0], kitchen_model.predict(obs)[0], rtol=1e-5, atol=1e-6)
    with_env = ADR.load(tmp_path / "kitchen", env=env)
    with_env.learn(5, reset_num_timesteps=False)
    assert with_env.num_timesteps == kitchen_model.num_timesteps + 5


def _flat_kitchen_env():
    return gym.wrappers.FlattenObservation(make_env("FrankaKitchen-v1", max_episode_steps=5))


def test_a_vec_env_of_flattened_dict_envs_is_taken_at_construction_and_by_set_env(kitchen_id, kitchen_model, tmp_path):
    """A VecEnv needs Box observations, so the error for a Dict VecEnv says to flatten each env: that advice
    must then be accepted (at construction the flat Box is compared with the dataset's Dict space)."""
    vec_env = DummyVecEnv([_flat_kitchen_env, _flat_kitchen_env])
    model = ADR("MlpPolicy", vec_env, dataset=kitchen_id, demonstrations=kitchen_id, n_demos=1, **SMALL)
    assert model.n_envs == 2 and model.observation_space == kitchen_model.observation_space
    obs, _ = make_env("FrankaKitchen-v1").reset(seed=0)
    assert model.predict(obs)[0].shape == (9,)
    kitchen_model.save(tmp_path / "kitchen")
    loaded = ADR.load(tmp_path / "kitchen")
    loaded.set_env(vec_env)  # SB3's pattern after loading without an env; any number of envs (ADR never steps)
    assert loaded.get_env().num_envs == 2
    loaded.set_env(make_env("FrankaKitchen-v1"))  # the Dict env itself, flattened as at construction
    assert loaded.get_env().observation_space == kitchen_model.observation_space


def test_adroit_door_trains_and_reports_success_rate(door_id):
    model = ADR("MlpPolicy", "AdroitHandDoor-v1", dataset=door_id, demonstrations=door_id, n_demos=1, **SMALL)
    model.learn(20)
    rate = success_rate(model, make_env("AdroitHandDoor-v1", max_episode_steps=10), n_eval_episodes=2)
    assert 0.0 <= rate <= 1.0
