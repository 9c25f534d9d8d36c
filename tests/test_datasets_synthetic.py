"""Synthetic Adroit / Kitchen datasets from scripted and noisy controllers."""

from __future__ import annotations

import minari
import numpy as np
import pytest

from sb3_adr.datasets.synthetic import make_synthetic_datasets


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.mark.filterwarnings("ignore:.*share an object")
def test_synthetic_kitchen_has_nested_dict_observations():
    ids = make_synthetic_datasets("FrankaKitchen-v1", episodes=1, ref_episodes=1, kinds=("scripted",))
    assert ids == {"scripted": "synthetic/kitchen/scripted-v0"}
    dataset = minari.load_dataset(ids["scripted"])
    episode = next(dataset.iterate_episodes())
    assert episode.observations["observation"].shape == (281, 59)
    assert set(episode.observations["desired_goal"]) == {"microwave", "kettle", "light switch", "slide cabinet"}
    metadata = dataset.storage.metadata
    assert (metadata["ref_min_score"], metadata["ref_max_score"]) == (0.0, 4.0)
    assert metadata["description"].startswith("SYNTHETIC")
    # The scripted controller completes at least one task (light switch / slide cabinet).
    assert np.sum(episode.rewards) >= 1


def test_synthetic_door_records_success_and_beats_random():
    ids = make_synthetic_datasets("AdroitHandDoor-v1", episodes=2, ref_episodes=1)
    assert set(ids.values()) == {f"synthetic/door/{kind}-v0" for kind in ("scripted", "noisy", "random")}
    returns = {}
    for kind, dataset_id in ids.items():
        dataset = minari.load_dataset(dataset_id)
        assert dataset.total_episodes == 2 and dataset.total_steps == 400
        episode = next(dataset.iterate_episodes())
        assert episode.observations.shape == (201, 39) and episode.infos["success"].shape == (201,)
        returns[kind] = np.mean([np.sum(ep.rewards) for ep in dataset.iterate_episodes()])
        assert "NOT the D4RL" in dataset.storage.metadata["description"]
    assert returns["scripted"] > returns["random"]


def test_synthetic_refuses_unknown_envs():
    with pytest.raises(ValueError, match="Hopper-v5"):
        make_synthetic_datasets("Hopper-v5")


def test_synthetic_refuses_existing_ids_before_writing_any_and_a_negative_noise():
    """With one of the three ids there already, writing the others first would leave a family made with two
    settings: nothing is written."""
    make_synthetic_datasets("AdroitHandDoor-v1", episodes=1, ref_episodes=1, kinds=("noisy",))
    with pytest.raises(FileExistsError, match="synthetic/door/noisy-v0 already exist"):
        make_synthetic_datasets("AdroitHandDoor-v1", episodes=1, ref_episodes=1)
    assert [d for d in minari.list_local_datasets() if d.startswith("synthetic/door")] == ["synthetic/door/noisy-v0"]
    with pytest.raises(ValueError, match=r"--noise \(noise\) must be >= 0"):
        make_synthetic_datasets("AdroitHandDoor-v1", noise=-1.0, prefix="other")
