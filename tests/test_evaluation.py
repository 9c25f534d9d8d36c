"""Scores: D4RL normalisation, reference scores from metadata or the D4RL table, Kitchen's task count."""

import minari
import numpy as np
import pytest

from sb3_adr.evaluation import (
    D4RL_REFERENCE_SCORES,
    env_family,
    kitchen_tasks_completed,
    normalized_score,
    reference_scores,
)


def test_normalized_score_is_d4rl_times_100():
    np.testing.assert_allclose(normalized_score([0.0, 50.0, 100.0], (0.0, 100.0)), [0.0, 50.0, 100.0])
    assert normalized_score(3234.3, D4RL_REFERENCE_SCORES["hopper"]) == pytest.approx(100.0)


def test_reference_scores_come_from_the_dataset_metadata(hopper_ids):
    dataset = minari.load_dataset(hopper_ids[0])
    low, high = reference_scores(dataset)
    assert (low, high) == (-20.0, 3234.0)
    assert normalized_score(high, (low, high)) == pytest.approx(100.0)
    assert float(minari.get_normalized_score(dataset, np.array(high))) == pytest.approx(1.0)


def test_d4rl_table_is_the_fallback_with_a_warning(halfcheetah_id):
    dataset = minari.load_dataset(halfcheetah_id)  # written without reference scores
    with pytest.warns(UserWarning, match="older env versions"):
        assert reference_scores(dataset) == D4RL_REFERENCE_SCORES["halfcheetah"]
    with pytest.warns(UserWarning):
        assert reference_scores("FrankaKitchen-v1") == (0.0, 4.0)
    with pytest.raises(ValueError, match="No reference scores"):
        reference_scores("Pendulum-v1")


def test_env_families():
    assert env_family("Hopper-v5") == "hopper" and env_family("AdroitHandDoor-v1") == "door"
    assert env_family("CartPole-v1") is None


def test_kitchen_task_count_counts_distinct_tasks():
    infos = [{"step_task_completions": ["microwave"]}, {"episode_task_completions": ["microwave", "kettle"]}, {}]
    assert kitchen_tasks_completed(infos) == 2


def test_reference_scores_accept_a_local_dataset_id(hopper_ids):
    assert reference_scores(hopper_ids[0]) == (-20.0, 3234.0)
    assert reference_scores("Hopper-v5") == D4RL_REFERENCE_SCORES["hopper"]  # an env id is still an env id


def test_reference_scores_of_a_missing_dataset_id_say_it_is_not_local(tmp_path, monkeypatch):
    from sb3_adr.data import DatasetNotFoundError

    def no_download(*args, **kwargs):
        raise AssertionError("reference_scores must not download unless asked")

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    monkeypatch.setattr(minari, "download_dataset", no_download)
    with pytest.raises(
        DatasetNotFoundError, match=r"'embedded/hopper/medium-v0' is not available locally.*datasets em"
    ):
        reference_scores("embedded/hopper/medium-v0")
    with pytest.raises(DatasetNotFoundError, match=r"'mujoco/hopper/nothing-v0' is not available locally"):
        reference_scores("mujoco/hopper/nothing-v0")


def test_a_namespaced_env_id_not_registered_is_no_dataset_id(tmp_path, monkeypatch):
    """``ALE/Pong-v5`` is registered only once ale_py is imported: it is still an env id, not a missing dataset."""
    from sb3_adr.data import DatasetNotFoundError

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    monkeypatch.setattr(minari, "download_dataset", _no_download)
    with pytest.raises(
        ValueError, match=r"'ALE/Pong-v5': it is neither a local Minari dataset nor a registered env"
    ) as error:
        reference_scores("ALE/Pong-v5")
    assert not isinstance(error.value, DatasetNotFoundError) and "minari download" not in str(error.value)
    with pytest.raises(ValueError, match=r"'phys2d/CartPole-v1': the env is not one of D4RL's"):
        reference_scores("phys2d/CartPole-v1")  # registered: the env-id path, as before


def test_a_local_dataset_id_with_one_slash_is_a_dataset_id(tmp_path, monkeypatch):
    """One slash and not registered, like ``ALE/Pong-v5``, but local: its metadata gives the scores."""
    from sb3_adr.datasets import collect_episodes, write_dataset
    from sb3_adr.envs import TARGET_REACH_ID

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    episodes = collect_episodes(TARGET_REACH_ID, None, n_episodes=1, seed=0)
    write_dataset("test/reach-v0", episodes, env_id=TARGET_REACH_ID, ref_min_score=-1.0, ref_max_score=1.0)
    assert reference_scores("test/reach-v0") == (-1.0, 1.0)


def _no_download(*args, **kwargs):
    raise AssertionError("reference_scores must not download unless asked")
