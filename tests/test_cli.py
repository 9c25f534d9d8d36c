"""The ``sb3-adr`` console script: behaviour training (resumable), dataset making, listing."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from sb3_adr.cli import build_parser, main
from sb3_adr.datasets.run_folder import list_replay_chunks, load_replay, read_checkpoints
from sb3_adr.machine import describe_machine

REPLAY_KEYS = {"obs", "next_obs", "actions", "rewards", "dones", "timeouts"}


@pytest.fixture(autouse=True)
def offline_minari(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 400-step SAC run on Hopper-v5 with checkpoints every 200 steps (shared by the tests of this module)."""
    out = tmp_path_factory.mktemp("behavior") / "Hopper-v5"
    argv = ["behavior", "train", "Hopper-v5", "--steps", "400", "--checkpoint-every", "200", "--out", str(out)]
    assert main([*argv, "--eval-episodes", "2", "--no-progress"]) == 0
    return out


def _help_of(argv):
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([*argv, "--help"])
    return exit_info.value.code


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["behavior"],
        ["behavior", "train"],
        ["behavior", "export-actor"],
        ["datasets"],
        ["datasets", "make"],
        ["datasets", "embedded"],
        ["datasets", "synthetic"],
        ["datasets", "list"],
        ["datasets", "info"],
    ],
)
def test_every_command_has_help(argv, capsys):
    assert _help_of(argv) == 0
    assert "usage: sb3-adr" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, default",
    [(["datasets", "make"], "(default: 1000000)"), (["behavior", "train"], "(default: 20000)")],
)
def test_sub_command_help_shows_the_defaults(argv, default, capsys):
    assert _help_of(argv) == 0
    assert default in " ".join(capsys.readouterr().out.split())


def test_help_shows_no_default_for_required_options_and_the_real_synthetic_defaults(capsys):
    from sb3_adr.datasets.synthetic import SYNTHETIC_ENVS

    assert _help_of(["behavior", "train"]) == 0
    assert "(default: None)" not in capsys.readouterr().out
    assert _help_of(["datasets", "synthetic"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: None)" not in text
    for config in SYNTHETIC_ENVS.values():
        assert f"{config['episodes']} {config['name']}" in text and f"{config['noise']} {config['name']}" in text


def test_remaking_existing_datasets_says_they_were_kept(capsys):
    argv = ["datasets", "embedded", "--ref-episodes", "1", "--no-progress"]  # embedded keeps what exists
    assert main([*argv, "--size", "2500"]) == 0
    first = capsys.readouterr().out.splitlines()
    assert len(first) == 4 and not any("kept" in line for line in first)
    assert main([*argv, "--size", "3000"]) == 0
    second = capsys.readouterr().out.splitlines()
    assert len(second) == 4 and all("already there: kept as it was; --force remakes it" in line for line in second)


def test_behavior_train_writes_the_shared_layout(tiny_run):
    records = read_checkpoints(tiny_run)
    assert [record["steps"] for record in records] == [200, 400]
    for record in records:
        assert {"steps", "mean_return", "std_return", "wall_s", "path"} <= set(record)
        assert (tiny_run / record["path"]).exists()
    chunks = list_replay_chunks(tiny_run)
    # At the callback of step N the transition of step N is not stored yet: rows 0..198, then 199..398.
    assert [(chunk.start, chunk.end) for chunk in chunks] == [(0, 199), (199, 399)]
    with np.load(chunks[0].path) as data:
        assert set(data.files) == REPLAY_KEYS
        assert all(data[key].dtype == np.float32 for key in REPLAY_KEYS)
        assert data["obs"].shape == (199, 11) and data["actions"].shape == (199, 3)
    replay = load_replay(tiny_run, 399)
    inside = np.flatnonzero(replay["dones"][:-1] == 0)
    np.testing.assert_allclose(replay["obs"][inside + 1], replay["next_obs"][inside])


def test_behavior_train_resumes_without_duplicating_checkpoints(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    # Leftovers of a kill during the checkpoint at 600: a half-written line, a stale zip and chunk.
    with open(run / "checkpoints.jsonl", "a") as file:
        file.write('{"steps": 600, "mean_ret')
    (run / "sac_600.zip").write_bytes(b"partial")
    (run / "replay_399_599.npz").write_bytes(b"partial")
    argv = ["behavior", "train", "Hopper-v5", "--steps", "600", "--checkpoint-every", "200", "--out", str(run)]
    assert main([*argv, "--eval-episodes", "2", "--no-progress"]) == 0
    lines = (run / "checkpoints.jsonl").read_text().splitlines()
    assert [json.loads(line)["steps"] for line in lines] == [200, 400, 600]
    chunks = list_replay_chunks(run)
    assert [(chunk.start, chunk.end) for chunk in chunks] == [(0, 199), (199, 399), (399, 598)]
    replay = load_replay(run, 598)
    # The episode in flight at the restart is cut at row 398 (a time-limit end); the next row starts afresh.
    assert replay["dones"][398] == 1 and replay["timeouts"][398] == 1
    # Running again with the same --steps does nothing.
    assert main([*argv, "--eval-episodes", "2", "--no-progress"]) == 0
    assert len((run / "checkpoints.jsonl").read_text().splitlines()) == 3


def test_behavior_train_refuses_a_folder_of_another_env(tiny_run, capsys):
    argv = ["behavior", "train", "Walker2d-v5", "--steps", "600", "--out", str(tiny_run), "--no-progress"]
    assert main(argv) == 2
    assert "Hopper-v5" in capsys.readouterr().err


def _replay_rows_kept(run, end):
    """Rows 0..end-1 of the run's replay, and how many belong to complete episodes."""
    replay = load_replay(run, end)
    done_rows = np.flatnonzero(replay["dones"] > 0.5)
    return replay, int(done_rows[-1]) + 1 if done_rows.size else 0


def test_datasets_make_whole_chain(tiny_run, capsys):
    import minari

    from sb3_adr.datasets import evaluate_returns

    argv = ["datasets", "make", "Hopper-v5", "--from", str(tiny_run), "--size", "300", "--ref-episodes", "2"]
    assert main([*argv, "--no-progress"]) == 0
    kinds = ["random", "medium", "medium-replay", "medium-expert", "expert"]
    datasets = {kind: minari.load_dataset(f"local/hopper/{kind}-v0") for kind in kinds}

    # Reference scores: random / expert mean returns over --ref-episodes episodes, the same in all five datasets.
    ref_min = float(np.mean(evaluate_returns("Hopper-v5", None, 2, seed=1_000_000)))
    for dataset in datasets.values():
        metadata = dataset.storage.metadata
        assert metadata["ref_min_score"] == pytest.approx(ref_min)
        assert metadata["ref_max_score"] == datasets["expert"].storage.metadata["ref_max_score"]
        assert metadata["num_episodes_average_score"] == 2
        assert "D4RL recipe" in metadata["description"] and "200: 31" in metadata["description"]
        assert f"Made on {describe_machine()}" in metadata["description"]  # other kernels, other data
        assert np.all(np.isfinite(minari.get_normalized_score(dataset, np.array([0.0, 100.0]))))

    # Rollout sizes: at most --size transitions, complete episodes only.
    for kind in ("random", "medium", "expert"):
        assert 0 < datasets[kind].total_steps <= 300
        for episode in datasets[kind].iterate_episodes():
            assert episode.terminations[-1] or episode.truncations[-1]
            assert len(episode.observations) == len(episode.actions) + 1
    merged = datasets["medium-expert"]
    assert merged.total_steps == datasets["medium"].total_steps + datasets["expert"].total_steps
    assert merged.total_episodes == datasets["medium"].total_episodes + datasets["expert"].total_episodes

    # Medium = the checkpoint nearest 1/3 of the best return (200 steps here); medium-replay = its 199 replay
    # rows, split on dones, without the trailing partial episode.
    records = read_checkpoints(tiny_run)
    assert max(records, key=lambda r: r["mean_return"])["steps"] == 400
    assert "sac_200" in datasets["medium"].storage.metadata["description"]
    replay, kept = _replay_rows_kept(tiny_run, 199)
    medium_replay = datasets["medium-replay"]
    assert medium_replay.total_steps == kept
    assert medium_replay.total_episodes == int(np.sum(replay["dones"][:kept] > 0.5))
    start = 0
    for episode in medium_replay.iterate_episodes():
        end = start + len(episode.actions)
        np.testing.assert_allclose(episode.observations[:-1], replay["obs"][start:end], rtol=1e-6)
        np.testing.assert_allclose(episode.observations[-1], replay["next_obs"][end - 1], rtol=1e-6)
        np.testing.assert_allclose(episode.actions, replay["actions"][start:end])
        np.testing.assert_allclose(episode.rewards, replay["rewards"][start:end], rtol=1e-6)
        timeout = replay["timeouts"][end - 1] > 0.5
        assert episode.truncations[-1] == timeout and episode.terminations[-1] == (not timeout)
        assert not np.any(episode.terminations[:-1] | episode.truncations[:-1])
        start = end
    capsys.readouterr()

    # Refusal to overwrite, --force, --only.
    assert main([*argv, "--no-progress"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main([*argv, "--no-progress", "--force", "--only", "medium,expert"]) == 0

    assert main(["datasets", "list", "--prefix", "local/hopper"]) == 0
    listing = capsys.readouterr().out
    assert all(f"local/hopper/{kind}-v0" in listing for kind in kinds)
    assert main(["datasets", "info", "local/hopper/medium-replay-v0", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["total_steps"] == kept and info["ref_min_score"] == pytest.approx(ref_min)
    from sb3_adr.datasets.info import dataset_fingerprint

    assert info["fingerprint"] == dataset_fingerprint("local/hopper/medium-replay-v0")

    # --version: datasets of another behaviour run get new ids; the v0 ones stay as they were.
    v0_description = minari.load_dataset("local/hopper/expert-v0").storage.metadata["description"]
    assert main([*argv, "--no-progress", "--version", "1", "--only", "expert", "--seed", "1"]) == 0
    assert "expert: local/hopper/expert-v1" in capsys.readouterr().out
    assert minari.load_dataset("local/hopper/expert-v1").storage.metadata["description"] != v0_description
    assert minari.load_dataset("local/hopper/expert-v0").storage.metadata["description"] == v0_description


def test_exported_actors_remake_the_rolled_out_datasets_exactly(tiny_run, tmp_path):
    """A folder with checkpoints.jsonl and the medium and expert actors only (no SAC zips, no replay) remakes the
    random, medium, expert and medium-expert datasets of the full run, fingerprint for fingerprint."""
    from sb3_adr.datasets.info import dataset_fingerprint
    from sb3_adr.datasets.make import choose_checkpoints

    bundle = tmp_path / "Hopper-v5"
    bundle.mkdir()
    shutil.copy(tiny_run / "checkpoints.jsonl", bundle)
    for record in choose_checkpoints(read_checkpoints(tiny_run)):
        steps = record["steps"]
        assert (
            main(
                [
                    "behavior",
                    "export-actor",
                    str(tiny_run / f"sac_{steps}.zip"),
                    "--out",
                    str(bundle / f"actor_{steps}.pt"),
                ]
            )
            == 0
        )
    kinds = "random,medium,expert,medium-expert"
    common = ["--size", "300", "--ref-episodes", "2", "--only", kinds, "--no-progress"]
    assert main(["datasets", "make", "Hopper-v5", "--from", str(tiny_run), "--prefix", "full", *common]) == 0
    assert main(["datasets", "make", "Hopper-v5", "--from", str(bundle), "--prefix", "bundle", *common]) == 0
    for kind in kinds.split(","):
        assert dataset_fingerprint(f"bundle/hopper/{kind}-v0") == dataset_fingerprint(f"full/hopper/{kind}-v0")


def test_datasets_make_portable_rolls_out_with_the_kernel_independent_forward_pass(tiny_run):
    """--portable reaches the rollouts (other data than without it, on the same seeds) and the description."""
    import minari

    from sb3_adr.datasets.info import dataset_fingerprint

    common = ["datasets", "make", "Hopper-v5", "--from", str(tiny_run), "--only", "expert", "--size", "300"]
    common += ["--ref-episodes", "1", "--no-progress"]
    assert main([*common, "--prefix", "plain"]) == 0
    assert main([*common, "--prefix", "portable", "--portable"]) == 0
    plain, portable = (minari.load_dataset(f"{prefix}/hopper/expert-v0") for prefix in ("plain", "portable"))
    assert "portable forward pass" in portable.storage.metadata["description"]
    assert "portable forward pass" not in plain.storage.metadata["description"]
    assert dataset_fingerprint(portable) != dataset_fingerprint(plain)
    first = (next(iter(d.iterate_episodes())).actions[:5] for d in (plain, portable))
    assert np.allclose(*first, atol=1e-5)  # the same actions up to rounding, at first


def test_datasets_make_refuses_a_run_of_another_env_before_any_rollout(tiny_run, tmp_path, capsys):
    """HalfCheetah-v5 and Walker2d-v5 have the same shapes: the run's recorded env must be compared, or a run of
    one would make datasets of the other without an error."""
    argv = ["datasets", "make", "Walker2d-v5", "--size", "300", "--ref-episodes", "2", "--no-progress"]
    assert main([*argv, "--from", str(tiny_run)]) == 2
    assert "is a behaviour run of Hopper-v5, not Walker2d-v5" in capsys.readouterr().err
    unnamed = tmp_path / "some-run"  # no state.json, no env-like name: the actors' shapes are checked instead
    shutil.copytree(tiny_run, unnamed)
    (unnamed / "state.json").unlink()
    assert main([*argv, "--from", str(unnamed)]) == 2
    assert "takes 11 observations and gives 3 actions, but Walker2d-v5 has 17 and 6" in capsys.readouterr().err


def test_medium_replay_without_replay_rows_fails_before_the_rollouts(tiny_run, tmp_path, monkeypatch, capsys):
    import sb3_adr.datasets.make as make

    bundle = tmp_path / "Hopper-v5"  # checkpoints.jsonl and actors only, as benchmarks/behavior/ holds
    bundle.mkdir()
    shutil.copy(tiny_run / "checkpoints.jsonl", bundle)
    monkeypatch.setattr(make, "collect_episodes", lambda *a, **k: pytest.fail("rolled out before refusing"))
    argv = ["datasets", "make", "Hopper-v5", "--from", str(bundle), "--size", "300", "--no-progress"]
    assert main(argv) == 2
    error = capsys.readouterr().err
    assert "hold no replay rows" in error and "--only random,medium,expert,medium-expert" in error


def test_a_kind_named_twice_is_made_once(tiny_run):
    argv = ["datasets", "make", "Hopper-v5", "--from", str(tiny_run), "--size", "300", "--ref-episodes", "2"]
    assert main([*argv, "--prefix", "twice", "--only", "random,random", "--no-progress"]) == 0


def test_a_finished_run_is_left_byte_for_byte_as_it_is(tiny_run, tmp_path, capsys):
    """Running a finished run's command again (a script, a Makefile) must not touch it: resuming would rewrite the
    last replay chunk, which can change a later medium-replay."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    before = {path.name: path.read_bytes() for path in run.iterdir()}
    argv = ["behavior", "train", "Hopper-v5", "--steps", "400", "--checkpoint-every", "200", "--out", str(run)]
    assert main([*argv, "--eval-episodes", "2", "--no-progress"]) == 0
    assert "nothing to do" in capsys.readouterr().err
    assert {path.name: path.read_bytes() for path in run.iterdir()} == before


@pytest.mark.parametrize(
    "option, value, shown", [("--seed", "1", "--seed 0"), ("--eval-episodes", "3", "--eval-episodes 2")]
)
def test_going_on_with_a_run_under_other_settings_is_refused(tiny_run, tmp_path, capsys, option, value, shown):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    argv = ["behavior", "train", "Hopper-v5", "--steps", "600", "--checkpoint-every", "200", "--out", str(run)]
    settings = {"--eval-episodes": "2", option: value}
    assert main([*argv, *[item for pair in settings.items() for item in pair], "--no-progress"]) == 2
    assert f"pass {shown} to go on with it" in capsys.readouterr().err
    assert len(read_checkpoints(run)) == 2


def test_a_half_written_first_checkpoint_line_does_not_break_the_run(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoints.jsonl").write_text('{"steps": 100, "mean_ret')  # a kill during the first append
    argv = ["behavior", "train", "Hopper-v5", "--steps", "100", "--checkpoint-every", "100", "--out", str(run)]
    assert main([*argv, "--eval-episodes", "1", "--no-progress"]) == 0
    assert [record["steps"] for record in read_checkpoints(run)] == [100]


def test_datasets_make_rejects_unknown_kinds(tiny_run):
    with pytest.raises(SystemExit, match="unknown dataset kind"):
        main(["datasets", "make", "Hopper-v5", "--from", str(tiny_run), "--only", "medium,bogus"])


def test_datasets_info_of_a_missing_id_names_it(capsys):
    assert main(["datasets", "info", "local/hopper/nothing-v0"]) == 2
    assert "local/hopper/nothing-v0" in capsys.readouterr().err


def test_export_actor_writes_plain_tensors_and_a_note(tiny_run, tmp_path):
    import torch

    out = tmp_path / "actor.pt"
    assert main(["behavior", "export-actor", str(tiny_run / "sac_400.zip"), "--out", str(out)]) == 0
    payload = torch.load(out, weights_only=True)
    assert set(payload["state_dict"]) == {
        f"{name}.{kind}" for name in ("latent_pi.0", "latent_pi.2", "mu", "log_std") for kind in ("weight", "bias")
    }
    note = json.loads(out.with_suffix(".json").read_text())
    assert note["env_id"] == "Hopper-v5" and note["recorded"]["steps"] == 400
    assert note["command"].startswith("sb3-adr behavior export-actor")


def test_behavior_train_on_spaces_sac_cannot_handle_says_so_and_makes_no_folder(tmp_path, capsys):
    out = tmp_path / "CartPole-v1"
    assert main(["behavior", "train", "CartPole-v1", "--steps", "10", "--out", str(out), "--no-progress"]) == 2
    assert "SB3 SAC cannot train on CartPole-v1: it has Discrete actions" in capsys.readouterr().err
    assert not out.exists()


def _commands(parser=None, path=()):
    """``{("datasets", "make"): parser, ...}``: every leaf command of ``sb3-adr``."""
    import argparse

    parser = parser or build_parser()
    found = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found.update(_commands(sub, (*path, name)))
    return found or {path: parser}


def _documented_commands():
    """The command lines of docs/datasets.md's "Commands" block, continuation lines joined."""
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "datasets.md").read_text()
    block = text.split("## Commands", 1)[1].split("```", 2)[1]
    lines: list[str] = []
    for line in block.splitlines():
        if line.startswith("sb3-adr "):
            lines.append(line)
        elif line.strip() and lines:
            lines[-1] += " " + line.strip()
    return lines


@pytest.mark.parametrize("path", sorted(_commands()))
def test_docs_list_every_option_that_help_shows(path):
    import re

    documented = [line for line in _documented_commands() if line.startswith("sb3-adr " + " ".join(path) + " ")]
    assert len(documented) == 1, f"docs/datasets.md's command list has no single line for `sb3-adr {' '.join(path)}`"
    options = [
        option
        for action in _commands()[path]._actions
        for option in action.option_strings
        if option.startswith("--") and option != "--help"
    ]
    missing = [option for option in options if not re.search(rf"{re.escape(option)}(?![\w-])", documented[0])]
    assert missing == [], f"docs/datasets.md lacks {missing} of `sb3-adr {' '.join(path)}`"


@pytest.mark.parametrize("path", sorted(_commands()))
def test_help_prints_real_defaults(path, capsys):
    assert _help_of(list(path)) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "None" not in text, f"`sb3-adr {' '.join(path)} --help` prints a None default"


def test_embedded_help_shows_its_size():
    from sb3_adr.datasets.embedded import DEFAULT_EMBEDDED_SIZE

    assert build_parser().parse_args(["datasets", "embedded"]).size == DEFAULT_EMBEDDED_SIZE == 50_000


def test_datasets_info_of_a_missing_remote_id_prints_the_options_of_this_machine(capsys):
    assert main(["datasets", "info", "mujoco/hopper/medium-v0"]) == 2
    error = capsys.readouterr().err
    assert "Traceback" not in error and len(error.splitlines()) <= 8
    assert error.startswith("sb3-adr: error: `ID`: Minari dataset 'mujoco/hopper/medium-v0' is not available locally")
    assert "- `sb3-adr datasets embedded` makes embedded/hopper/" in error
    assert "- where there is network: `minari download mujoco/hopper/medium-v0`" in error
    assert "lists the ways to get it" not in error  # the generic hint gives way to the advice


def test_datasets_info_of_a_d4rl_name_names_the_minari_id(capsys):
    assert main(["datasets", "info", "hopper-medium-v2"]) == 2
    error = capsys.readouterr().err
    assert "is a D4RL name, not a Minari id: Minari's is 'mujoco/hopper/medium-v0'" in error
    assert "`minari download mujoco/hopper/medium-v0`" in error and "minari download hopper-medium-v2" not in error


def test_datasets_make_takes_the_version_from_the_run_folder(tiny_run, tmp_path, capsys):
    """benchmarks/behavior/Walker2d-v5-v1 remakes the -v1 datasets: without --version, so does a folder so named."""
    import minari

    folder = tmp_path / "Hopper-v5-v3"
    shutil.copytree(tiny_run, folder)
    argv = ["datasets", "make", "Hopper-v5", "--from", str(folder), "--only", "random", "--size", "300"]
    argv += ["--ref-episodes", "1", "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "random: local/hopper/random-v3" in out and "--version 3, from the run folder's name" in out
    assert minari.load_dataset("local/hopper/random-v3").total_steps > 0
    assert main([*argv, "--version", "5"]) == 0  # an explicit --version wins
    assert "random: local/hopper/random-v5" in capsys.readouterr().out


def test_datasets_make_portable_from_a_versioned_folder_asks_for_a_version(tiny_run, tmp_path, capsys):
    folder = tmp_path / "Hopper-v5-v1"
    shutil.copytree(tiny_run, folder)
    argv = ["datasets", "make", "Hopper-v5", "--from", str(folder), "--only", "expert", "--portable", "--no-progress"]
    assert main(argv) == 2
    error = capsys.readouterr().err
    assert "records the -v1 datasets of Hopper-v5" in error and "--version 2" in error


def test_the_version_a_folder_records():
    from sb3_adr.datasets.make import dataset_version_for, recorded_dataset_version

    assert recorded_dataset_version("benchmarks/behavior/Walker2d-v5-v1", "Walker2d-v5") == 1
    assert recorded_dataset_version("runs/behavior/Walker2d-v5", "Walker2d-v5") is None
    assert recorded_dataset_version("runs/Ant-v5-v1", "Walker2d-v5") is None
    assert dataset_version_for("runs/behavior/Walker2d-v5", "Walker2d-v5", None) == 0
    assert dataset_version_for("x/Walker2d-v5-v1", "Walker2d-v5", None) == 1
    assert dataset_version_for("x/Walker2d-v5-v1", "Walker2d-v5", 2, portable=True) == 2
    with pytest.raises(ValueError, match="--version 2"):
        dataset_version_for("x/Walker2d-v5-v1", "Walker2d-v5", None, portable=True)


def test_a_failing_advice_still_shows_the_error(monkeypatch, capsys):
    import sb3_adr.datasets.advice as advice

    def broken(error):
        raise RuntimeError("boom")

    monkeypatch.setattr(advice, "advice_for", broken)
    assert main(["datasets", "info", "mujoco/hopper/medium-v0"]) == 2
    error = capsys.readouterr().err
    assert "'mujoco/hopper/medium-v0' is not available locally" in error and "no advice: RuntimeError: boom" in error


def test_a_reader_that_closes_the_pipe_gets_no_traceback(tmp_path):
    """``sb3-adr datasets list | grep -q ...`` closes the pipe early: the command exits 1, with no traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # closed before the command starts, so its first write fails whatever the timing
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "datasets"), "HF_HUB_OFFLINE": "1"}
    try:
        done = subprocess.run(
            [sys.executable, "-m", "sb3_adr.cli", "datasets", "list"],
            stdout=write_end,
            stderr=subprocess.PIPE,
            env=env,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert "BrokenPipeError" not in done.stderr and "Traceback" not in done.stderr
    assert done.returncode == 1
