"""Rollouts into Minari episode buffers and the safe dataset writer."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import minari
import numpy as np
import pytest

from sb3_adr.datasets import collect_episodes, evaluate_returns, write_dataset
from sb3_adr.datasets.writer import LOCK_DIR, datasets_root


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    """A fresh, empty Minari dataset root, offline."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return tmp_path / "datasets"


def _write_hopper(dataset_id: str, n_transitions: int = 200, seed: int = 0, **kwargs) -> minari.MinariDataset:
    episodes = collect_episodes("Hopper-v5", None, n_transitions=n_transitions, seed=seed)
    return write_dataset(
        dataset_id,
        episodes,
        env_id="Hopper-v5",
        ref_min_score=-20.0,
        ref_max_score=3000.0,
        description="test",
        algorithm_name="random",
        **kwargs,
    )


def test_collect_episodes_stops_at_budget_and_drops_partial_episode():
    episodes = collect_episodes("Hopper-v5", None, n_transitions=200, seed=0)
    lengths = [len(ep) for ep in episodes]
    assert 0 < sum(lengths) <= 200
    for episode in episodes:
        assert episode.observations.shape == (len(episode) + 1, 11)
        assert episode.actions.shape == (len(episode), 3)
        assert episode.terminations[-1] or episode.truncations[-1]
        assert not np.any(episode.terminations[:-1]) and not np.any(episode.truncations[:-1])


def test_collect_episodes_keeps_partial_episode_when_asked():
    episodes = collect_episodes("Hopper-v5", None, n_transitions=50, seed=0, drop_partial=False)
    assert sum(len(ep) for ep in episodes) == 50
    assert episodes[-1].truncations[-1]


def test_collect_episodes_is_reproducible_and_counts_episodes():
    first = collect_episodes("Hopper-v5", None, n_episodes=3, seed=4)
    second = collect_episodes("Hopper-v5", None, n_episodes=3, seed=4)
    assert len(first) == 3
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.observations, b.observations)
        np.testing.assert_array_equal(a.actions, b.actions)


def test_collect_episodes_needs_a_budget():
    with pytest.raises(ValueError, match="n_transitions or n_episodes"):
        collect_episodes("Hopper-v5", None)


def test_evaluate_returns_matches_collected_returns():
    returns = evaluate_returns("Hopper-v5", None, n_episodes=3, seed=7)
    episodes = collect_episodes("Hopper-v5", None, n_episodes=3, seed=7)
    np.testing.assert_allclose(returns, [np.sum(ep.rewards) for ep in episodes])


def test_write_dataset_round_trips_with_reference_scores(minari_root):
    dataset = _write_hopper("local/hopper/test-v0")
    loaded = minari.load_dataset("local/hopper/test-v0")
    assert loaded.total_steps == dataset.total_steps > 0
    assert 0 < loaded.total_steps <= 200
    episode = next(loaded.iterate_episodes())
    assert episode.observations.shape == (len(episode.actions) + 1, 11)
    assert episode.actions.shape[1] == 3
    metadata = loaded.storage.metadata
    assert metadata["ref_min_score"] == -20.0 and metadata["ref_max_score"] == 3000.0
    assert metadata["dataset_id"] == "local/hopper/test-v0"
    np.testing.assert_allclose(minari.get_normalized_score(loaded, np.array([-20.0, 3000.0])), [0.0, 1.0])
    assert "local/hopper/test-v0" in minari.list_local_datasets()
    # Nothing half-written is left visible, and namespaces exist.
    assert sorted(p.name for p in minari_root.iterdir() if not p.name.startswith(".")) == ["local"]
    assert (minari_root / "local" / "namespace_metadata.json").exists()
    assert (minari_root / "local" / "hopper" / "namespace_metadata.json").exists()


def test_write_dataset_refuses_to_overwrite_without_force(minari_root):
    _write_hopper("local/hopper/test-v0", n_transitions=100)
    with pytest.raises(FileExistsError, match=r"local/hopper/test-v0.*--force"):
        _write_hopper("local/hopper/test-v0", n_transitions=100)
    replaced = _write_hopper("local/hopper/test-v0", n_transitions=300, seed=1, force=True)
    assert replaced.total_steps > 200
    assert minari.load_dataset("local/hopper/test-v0").total_steps == replaced.total_steps


@pytest.mark.parametrize("bad_id", ["local/hopper/no-version", "bad id-v0"])
def test_write_dataset_rejects_malformed_ids(minari_root, bad_id):
    with pytest.raises(ValueError, match="id"):
        _write_hopper(bad_id, n_transitions=30)


def test_two_processes_writing_the_same_id_do_not_corrupt_it(minari_root):
    script = textwrap.dedent(
        """
        import sys
        from sb3_adr.datasets import collect_episodes, write_dataset
        episodes = collect_episodes("Hopper-v5", None, n_transitions=300, seed=int(sys.argv[1]))
        try:
            write_dataset("local/hopper/race-v0", episodes, env_id="Hopper-v5", ref_min_score=0.0,
                          ref_max_score=1.0, description="race", algorithm_name="random")
            print("WROTE", sum(len(e) for e in episodes))
        except FileExistsError:
            print("REFUSED")
        """
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", script, str(seed)], stdout=subprocess.PIPE, text=True)
        for seed in (0, 1)
    ]
    outputs = [proc.communicate(timeout=120)[0].split() for proc in procs]
    assert sorted(out[0] for out in outputs) == ["REFUSED", "WROTE"]
    written_steps = next(int(out[1]) for out in outputs if out[0] == "WROTE")
    dataset = minari.load_dataset("local/hopper/race-v0")
    assert dataset.total_steps == written_steps
    assert sum(len(ep.actions) for ep in dataset.iterate_episodes()) == written_steps
    assert (datasets_root() / LOCK_DIR).is_dir()


@pytest.mark.filterwarnings("ignore:.*share an object")
def test_kitchen_nested_dict_observations_round_trip(minari_root):
    episodes = collect_episodes("FrankaKitchen-v1", None, n_transitions=300, seed=0)
    dataset = write_dataset(
        "synthetic/kitchen/test-v0",
        episodes,
        env_id="FrankaKitchen-v1",
        ref_min_score=0.0,
        ref_max_score=4.0,
        description="test",
        algorithm_name="random",
    )
    episode = next(dataset.iterate_episodes())
    steps = len(episode.actions)
    assert episode.observations["observation"].shape == (steps + 1, 59)
    assert episode.observations["achieved_goal"]["kettle"].shape == (steps + 1, 7)
    assert episode.observations["desired_goal"]["microwave"].shape == (steps + 1, 1)
    # Observations are copies: consecutive kitchen observations differ (the env reuses its arrays).
    assert not np.array_equal(episode.observations["observation"][0], episode.observations["observation"][-1])


def test_adroit_success_info_round_trips(minari_root):
    episodes = collect_episodes("AdroitHandDoor-v1", None, n_episodes=1, seed=0, info_keys=("success",))
    dataset = write_dataset(
        "synthetic/door/test-v0",
        episodes,
        env_id="AdroitHandDoor-v1",
        ref_min_score=-56.51,
        ref_max_score=2880.57,
        description="test",
        algorithm_name="random",
    )
    episode = next(dataset.iterate_episodes())
    assert episode.observations.shape == (201, 39)
    assert episode.actions.shape == (200, 28)
    assert episode.infos["success"].shape == (201,)
    metadata = json.loads((datasets_root() / "synthetic/door/test-v0/data/metadata.json").read_text())
    assert metadata["ref_max_score"] == pytest.approx(2880.57)


def test_fingerprint_tells_data_apart_not_files(minari_root):
    """Same episodes written twice (other ids, other files, other times): same fingerprint; any change in the
    data or the reference scores: another."""
    import copy

    from sb3_adr.datasets.info import dataset_fingerprint

    episodes = collect_episodes("Hopper-v5", None, n_transitions=200, seed=0)
    common = dict(env_id="Hopper-v5", ref_min_score=-20.0, description="test", algorithm_name="random")
    first = write_dataset("local/hopper/a-v0", episodes, ref_max_score=3000.0, **common)
    again = write_dataset("local/hopper/b-v0", copy.deepcopy(episodes), ref_max_score=3000.0, **common)
    fingerprint = dataset_fingerprint(first)
    assert len(fingerprint) == 16 and dataset_fingerprint(again) == fingerprint
    assert dataset_fingerprint("local/hopper/a-v0") == fingerprint

    changed = copy.deepcopy(episodes)
    changed[-1].actions[-1, 0] += 1e-3
    assert dataset_fingerprint(write_dataset("local/hopper/c-v0", changed, ref_max_score=3000.0, **common)) != (
        fingerprint
    )
    rescored = write_dataset("local/hopper/d-v0", copy.deepcopy(episodes), ref_max_score=3001.0, **common)
    assert dataset_fingerprint(rescored) != fingerprint


def test_fingerprint_reads_dict_observations(minari_root):
    import copy

    from sb3_adr.datasets.info import dataset_fingerprint

    episodes = collect_episodes("FrankaKitchen-v1", None, n_transitions=300, seed=0)
    common = {"env_id": "FrankaKitchen-v1", "description": "test", "algorithm_name": "random"}
    dataset = write_dataset("synthetic/kitchen/fp-v0", copy.deepcopy(episodes), **common)
    assert len(dataset_fingerprint(dataset)) == 16
    episodes[0].observations["desired_goal"]["kettle"][3, 0] += 1e-3  # one value, deep in the nested Dict
    assert dataset_fingerprint(write_dataset("synthetic/kitchen/fp2-v0", episodes, **common)) != (
        dataset_fingerprint(dataset)
    )
