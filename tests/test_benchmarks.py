"""benchmarks/run_all.py and benchmarks/report.py on tiny self-made Hopper datasets (the ``smoke`` profile).

Each test is a property users rely on: the records carry the protocol's fields (final score as the headline, the
max over training beside it), a rerun skips finished runs, a killed run resumes from its checkpoint *exactly*,
a truncated last line of runs.jsonl does not corrupt later appends, one driver holds an --out, the report writes
its tables and figures, and the process-pool and Ray backends give the same kind of records. ``benchmarks/`` is not
a package: its modules are imported from that folder, as ``run_all.py`` itself does.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import sys
from pathlib import Path

import minari
import numpy as np
import pytest
import torch

from sb3_adr import machine
from tests.conftest import offline_minari

BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH_DIR))
sys.path.insert(0, str(BENCH_DIR / "tools"))  # the measurement scripts beside the harness

import _bench_config  # noqa: E402
import _bench_data  # noqa: E402
import _bench_datasets  # noqa: E402
import _bench_density  # noqa: E402
import _bench_exec  # noqa: E402
import _bench_io  # noqa: E402
import _bench_plan  # noqa: E402
import _bench_worker  # noqa: E402
import report  # noqa: E402
import run_all  # noqa: E402
import warm_start_curves  # noqa: E402
import weight_ranking  # noqa: E402

HOPPER_REF = (-20.0, 3234.0)
ALGORITHMS = ["adr_upper_bound", "adr_density_ratio", "bc_all", "bc_demos"]
# The test task is called hopper-medium (under its own source "tiny") so that the report puts the paper's
# published hopper-medium number beside it.
SUITE = """
suite: tiny
defaults: {domain: gym_mujoco, n_demos: 2}
tasks:
  hopper-medium:
    env_id: Hopper-v5
    tiny: {dataset: tiny/hopper/medium-v0, demonstrations: tiny/hopper/expert-v0}
"""


def _controller(obs: np.ndarray) -> np.ndarray:
    """A fixed smooth controller: D* that differs from the random D^ in a learnable way."""
    return np.clip(np.tanh(obs[2:5] * 2.0), -1.0, 1.0).astype(np.float32)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """A temporary Minari root with the tiny datasets, and the task list that points at them."""
    from sb3_adr.datasets import collect_episodes, write_dataset

    root = tmp_path_factory.mktemp("bench")
    patch = offline_minari(root / "datasets")
    for dataset_id, policy, budget in [
        ("tiny/hopper/medium-v0", None, {"n_transitions": 600}),
        ("tiny/hopper/expert-v0", _controller, {"n_episodes": 3}),
    ]:
        episodes = collect_episodes("Hopper-v5", policy, seed=len(dataset_id), **budget)
        low, high = HOPPER_REF
        write_dataset(
            dataset_id, episodes, env_id="Hopper-v5", ref_min_score=low, ref_max_score=high, description="test",
            algorithm_name="random" if policy is None else "controller",
        )  # fmt: skip
    suite = root / "tiny_suite.yaml"
    suite.write_text(SUITE)
    yield {"root": root, "suite": str(suite)}
    patch.undo()


def _args(bench, out: Path, *extra: str) -> list[str]:
    return [
        "--profile", "smoke", "--source", "tiny", "--tasks", "hopper-*", "--suite-file", bench["suite"],
        "--out", str(out), "--no-progress", *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def first_run(bench):
    """One smoke run of ADR (two objectives sharing one pair of estimators) and both BC baselines."""
    out = bench["root"] / "results"
    assert run_all.main(_args(bench, out, "--algorithms", *ALGORITHMS)) == 0
    return out


def _smoke_plan(bench, algorithms: list[str], seeds: list[int], out) -> _bench_plan.Plan:
    """The smoke profile's plan for these algorithms and seeds on the tiny hopper task."""
    config = _bench_config.load_config(extra_suites=[bench["suite"]])
    tasks = _bench_config.select_tasks(config, "tiny", ["hopper-*"])
    resolved = _bench_config.resolve_algorithms(config, algorithms)
    return _bench_plan.make_plan(tasks, resolved, seeds, config.profiles["smoke"], out)


def _records(out: Path) -> list[dict]:
    return _bench_io.read_records(out / "runs.jsonl")


# ------------------------------------------------------------------------------------------------ configs
def test_configs_define_the_papers_tasks_and_budgets():
    config = _bench_config.load_config()
    gym = config.suites["gym_mujoco"]
    assert len(gym) == 12 and len(config.suites["adroit"]) == 8 and len(config.suites["kitchen"]) == 3
    for name in gym:
        local, minari = config.tasks[(name, "local")], config.tasks[(name, "minari")]
        assert local.n_demos == 5 and local.unavailable is None
        # walker2d and ant read -v1: datasets remade from new behaviour runs (benchmarks/configs/gym_mujoco.yaml);
        # walker2d-medium-expert -v2: the same run, rolled out with --portable
        version = "v1" if name.startswith(("walker2d", "ant")) else "v0"
        version = "v2" if name == "walker2d-medium-expert" else version
        assert local.demonstrations.endswith(f"/expert-{version}") and local.dataset.endswith(f"-{version}")
        assert (minari.unavailable is None) == name.endswith("-medium")
        assert local.paper_objective == ("weighted" if name == "halfcheetah-medium-replay" else "upper_bound")
    door = config.tasks[("door-human", "minari")]
    assert door.n_demos == 1 and door.success_rate and door.dataset == door.demonstrations == "D4RL/door/human-v2"
    assert config.tasks[("kitchen-mixed", "local")].reference == (0.0, 4.0)
    published = config.published["adr"]
    assert set(published) == set(gym) | set(config.suites["adroit"]) | set(config.suites["kitchen"])
    assert published["hopper-medium-expert"] == [109.1, 3.2] and published["pen-human"] == [120.6, 10.3]
    paper = config.profiles["paper"]
    assert (paper.density_steps, paper.updates, paper.batch_size, paper.seeds) == (100_000, 500_000, 64, (0, 2, 4, 6))
    assert config.profiles["standard"].seeds == (0, 2, 4, 6)
    assert run_all.DEFAULT_PROFILE == "quick" and config.profiles["quick"].source == "embedded"
    assert {("hopper-medium", "embedded"), ("hopper-medium-expert", "embedded")} <= set(config.tasks)


def test_plan_trains_estimators_once_per_task_seed_and_lambda():
    config = _bench_config.load_config()
    tasks = _bench_config.select_tasks(config, "local", ["hopper-medium"])
    algorithms = _bench_config.resolve_algorithms(config, list(config.algorithms))
    names = [a.name for a in algorithms]
    assert "adr_no_dwr" not in names and names.count("bc_all") == 1  # without DWR = BC on D, run once
    plan = _bench_plan.make_plan(tasks, algorithms, [0, 2], config.profiles["standard"], "out")
    assert len(plan.runs) == 2 * len(algorithms)
    assert sorted((job.ade_weight, job.seed) for job in plan.density_jobs) == [(0.0, 0), (0.0, 2), (1.0, 0), (1.0, 2)]
    by_name = {run.algorithm.name: run for run in plan.runs if run.seed == 0}
    assert by_name["bc_all"].density is None and by_name["bc_demos"].density is None
    assert by_name["adr_upper_bound"].density is by_name["adr_weighted"].density is by_name["adr_max_ade"].density
    assert by_name["adr_no_ade"].density.ade_weight == 0.0


def test_the_reports_progress_plans_the_runs_run_all_would_run():
    config = _bench_config.load_config()
    for profile in ("standard", "paper"):
        args = run_all.build_parser().parse_args(["--profile", profile, "--source", "local"])
        plan, _, _ = run_all.plan_from_args(args, config, "")
        assert report.planned_runs(config, profile, "local") == [
            (r.task.name, r.algorithm.name, r.seed) for r in plan.runs
        ]


def test_dry_run_of_the_paper_profile_marks_tasks_missing_from_the_official_remote(capsys):
    assert run_all.main(["--profile", "paper", "--source", "minari", "--tasks", "hopper-*", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "skipping hopper-medium-replay: unavailable" in out and "skipping hopper-medium-expert" in out
    assert "paper__minari__hopper-medium__adr_upper_bound__s6" in out


def test_missing_local_dataset_is_skipped_with_how_to_make_it(bench, tmp_path, capsys):
    args = ["--profile", "smoke", "--source", "local", "--tasks", "walker2d-medium", "--out", str(tmp_path)]
    assert run_all.main([*args, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "`sb3-adr datasets make Walker2d-v5 --from BEHAVIOR_DIR --version 1`" in out
    assert "`sb3-adr behavior train Walker2d-v5 --out BEHAVIOR_DIR`" in out and "benchmarks/behavior/" in out
    # A task whose datasets need another recipe names it (its source block's own hint).
    args[args.index("walker2d-medium")] = "walker2d-medium-expert"
    assert run_all.main([*args, "--no-progress"]) == 0
    assert "--from benchmarks/behavior/Walker2d-v5-v1 --version 2 --portable" in capsys.readouterr().out


def test_a_source_the_profiles_tasks_lack_says_to_pass_tasks(capsys):
    assert run_all.main(["--source", "local", "--dry-run"]) == 2  # quick profile: embedded tasks only
    assert "profile 'quick' runs the task lists ['embedded'], which have no task of --source 'local'" in (
        capsys.readouterr().err
    )


def test_unknown_task_pattern_is_an_error_that_lists_the_tasks(capsys):
    assert run_all.main(["--source", "local", "--tasks", "no-such-task*", "--dry-run"]) == 2
    assert "hopper-medium" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ runs.jsonl
def test_records_carry_final_score_max_score_and_every_evaluation(first_run):
    from sb3_adr.datasets.info import dataset_fingerprint

    records = _records(first_run)
    fingerprints = [dataset_fingerprint("tiny/hopper/medium-v0"), dataset_fingerprint("tiny/hopper/expert-v0")]
    assert sorted(r["algorithm"] for r in records) == sorted(ALGORITHMS)
    for record in records:
        updates = [update for update, _ in record["evaluations"]]
        scores = [score for _, score in record["evaluations"]]
        assert updates == [50, 100, 150, 200]  # every evaluation is kept
        assert record["final_score"] == pytest.approx(np.mean(scores[-2:]))  # smoke: final window of 2
        assert record["max_score"] == pytest.approx(max(scores))
        assert record["max_score_protocol"] == "max over evaluations (the paper's protocol)"
        identity = (record["task"], record["seed"], record["profile"], record["source"])
        assert identity == ("hopper-medium", 0, "smoke", "tiny")
        assert record["wall_s"] > 0 and record["git_commit"] and record["resumed"] == 0
        assert [record["dataset_fingerprint"], record["demonstrations_fingerprint"]] == fingerprints
        assert record["versions"]["torch"] and record["machine"]["cpus"] and "hostname" not in record["machine"]
        assert record["machine"]["kernels"]["torch_cpu"] == torch.backends.cpu.get_cpu_capability()
        assert (first_run / record["actions_file"]).exists()
        assert (first_run / "logs" / record["key"] / "run.log").exists()
        assert not (first_run / "checkpoints" / record["key"]).exists()  # removed once the record is durable
    by_name = {r["algorithm"]: r for r in records}
    assert by_name["adr_upper_bound"]["density_file"] == by_name["adr_density_ratio"]["density_file"]
    assert len([p for p in (first_run / "density").glob("*.pt") if not p.name.endswith(".weights.pt")]) == 1
    assert len(list((first_run / "density").glob("*.weights.pt"))) == 1  # W, computed once for both objectives
    assert "density_file" not in by_name["bc_all"] and by_name["bc_demos"]["policy_data"] == "demonstrations"
    assert "| hopper-medium | paper ADR (published) |" in (first_run / "summary.md").read_text()


def test_the_main_jobs_output_folder_ships_without_records():
    """`make run` on a fresh clone must train: no finished runs of the default profile in the default --out."""
    import subprocess

    repo = BENCH_DIR.parent
    listed = subprocess.run(["git", "ls-files", "results/runs.jsonl"], cwd=repo, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout")
    assert listed.stdout == "", "results/runs.jsonl is committed: make run would find its runs finished"


@pytest.fixture
def repo_with_our_gitignore(tmp_path):
    """An empty git repository with the project's .gitignore: what it keeps out of commits."""
    import subprocess

    shutil.copy(BENCH_DIR.parent / ".gitignore", tmp_path / ".gitignore")
    if subprocess.run(["git", "init", "-q", str(tmp_path)], capture_output=True).returncode != 0:
        pytest.skip("no git")
    return tmp_path


def test_virtual_environments_linked_into_a_checkout_are_ignored(repo_with_our_gitignore):
    """A second worktree that links the first's ``.venv`` / ``.venv-oracle`` (``ln -s``) must not commit the links:
    git overwrites ignored files, so merging such a commit replaces the first checkout's environment by a link."""
    import subprocess

    tmp_path = repo_with_our_gitignore
    for name in (".venv", ".venv-oracle"):
        (tmp_path / name).symlink_to(tmp_path / "elsewhere" / name)
    untracked = subprocess.run(["git", "status", "--porcelain"], cwd=tmp_path, capture_output=True, text=True).stdout
    assert untracked.split() == ["??", ".gitignore"]


def test_the_records_and_action_samples_of_results_are_committed_the_rest_is_not(repo_with_our_gitignore):
    """runs.jsonl and actions/*.npz (the t-SNE's input, ~20-45 KB a run) go into git, so a clone can redraw every
    figure; checkpoints, density estimators and locks stay out."""
    from tests.conftest import untracked_after_writing

    kept = ["results/standard/runs.jsonl", "results/standard/actions/standard__local__t__bc_all__s0.npz"]
    dropped = ["results/standard/checkpoints/k.zip", "results/standard/density/k.weights.pt", "results/x/locks/k"]
    assert untracked_after_writing(repo_with_our_gitignore, kept + dropped) == sorted([".gitignore", *kept])


def test_rerun_skips_finished_runs(bench, first_run, capsys):
    lines_before = (first_run / "runs.jsonl").read_text().count("\n")
    assert run_all.main(_args(bench, first_run, "--algorithms", *ALGORITHMS)) == 0
    out = capsys.readouterr().out
    assert "0 runs to do, 4 already finished" in out
    assert "nothing to do: all 4 runs of profile smoke are finished" in out and "make run-again" in out
    assert (first_run / "runs.jsonl").read_text().count("\n") == lines_before


def test_a_record_on_other_datasets_is_run_again_other_settings_are_kept(bench, tmp_path, capsys):
    """A task that now names other datasets (remade as -v1) reruns its runs; an edited budget does not."""
    (run,) = _smoke_plan(bench, ["bc_all"], [0], tmp_path).runs
    same = {"key": run.key, "dataset": run.task.dataset, "demonstrations": run.task.demonstrations}
    plan = _bench_plan.Plan(runs=[run], density_jobs=[])
    assert run_all.drop_finished(plan, [{**same, "settings_hash": run.settings_hash}])[1] == 1
    assert run_all.drop_finished(plan, [{**same, "settings_hash": "0" * 12}])[1] == 1
    assert "kept as it is" in capsys.readouterr().err
    older = {**same, "dataset": "tiny/hopper/medium-v1", "settings_hash": "0" * 12}
    todo, n_finished = run_all.drop_finished(plan, [older])
    assert n_finished == 0 and todo.runs == [run]
    assert "running it again" in capsys.readouterr().err
    assert run_all.drop_finished(plan, [{**same, "n_demos": run.task.n_demos + 1}])[1] == 0  # another D*
    assert run_all.drop_finished(plan, [{"key": run.key, "settings_hash": run.settings_hash}])[1] == 1
    # a record on the current data counts even when one on other data was appended after it (a late old process)
    current = {**same, "settings_hash": run.settings_hash}
    assert run_all.drop_finished(plan, [current, older])[1] == 1


def test_a_task_whose_data_changed_under_its_id_is_skipped_with_the_fix(bench, first_run, tmp_path, capsys):
    (record, *_) = _records(first_run)
    out = tmp_path / "out"
    out.mkdir()
    _bench_io.append_record(out / "runs.jsonl", {**record, "dataset_fingerprint": "0" * 16})
    assert run_all.main(_args(bench, out, "--algorithms", "bc_demos")) == 0
    printed = capsys.readouterr().out
    assert "skipping hopper-medium: its datasets tiny/hopper/medium-v0" in printed and "--version N" in printed
    assert "0 runs to do" in printed and len(_records(out)) == 1
    assert "another CPU" not in printed  # the record was made here: no CPU to blame
    elsewhere = {**record, "dataset_fingerprint": "0" * 16, "machine": {**record["machine"], "cpu_model": "Other CPU"}}
    (message,) = run_all.changed_data(
        _bench_config.select_tasks(_bench_config.load_config(extra_suites=[bench["suite"]]), "tiny", ["hopper-medium"]),
        [elsewhere],
    ).values()
    assert "Those runs were made on Other CPU" in message and "Remaking on another machine" in message
    # Where the record does not say (older records), no CPU is blamed; the same CPU with other kernels is named.
    assert _bench_datasets._other_cpu_note([{"dataset_fingerprint": "x"}, {"machine": None}]) == ""
    here = record["machine"]
    baseline = machine._capabilities()["numpy_baseline"][-1]  # numpy's baseline runs on every CPU numpy runs on
    other_numpy = {**here, "kernels": {**here["kernels"], "numpy_simd": baseline}}
    note = _bench_datasets._other_cpu_note([{"machine": other_numpy}])
    assert f"{here['cpu_model']} with other numpy_simd kernels" in note
    # the note says how to choose it here (what the settings do: test_machine.py)
    assert "remake the datasets (--force) with `NPY_DISABLE_CPU_FEATURES=" in note
    out_of_reach = {**here, "kernels": {**here["kernels"], "libm": "another libc 0.1"}}
    assert "Their libm kernels cannot be chosen on this machine" in _bench_datasets._other_cpu_note(
        [{"machine": out_of_reach}]
    )
    assert _bench_datasets._other_cpu_note([{"machine": here}]) == ""
    # The same record with the fingerprints of the data as it is: the task runs.
    (task,) = _bench_config.select_tasks(_bench_config.load_config(extra_suites=[bench["suite"]]), "tiny", ["hopper-*"])
    assert run_all.changed_data([task], [record]) == {}


def test_estimators_of_other_data_are_set_aside_not_reused(bench, tmp_path):
    import dataclasses

    (job,) = _smoke_plan(bench, ["adr_upper_bound"], [0], tmp_path).density_jobs
    assert _bench_density.train_density(job)["reused"] is False
    assert _bench_density.train_density(job)["reused"] is True
    info = json.loads(job.path.with_suffix(".json").read_text())
    assert info["ids"] == ["tiny/hopper/medium-v0", "tiny/hopper/expert-v0", 2]
    assert len(info["dataset_fingerprint"]) == 16
    other_task = dataclasses.replace(job.task, dataset="tiny/hopper/expert-v0")
    assert _bench_density.train_density(dataclasses.replace(job, task=other_task))["reused"] is False
    kept = sorted(p.name.split(".other-data-")[0] for p in job.path.parent.glob("*.other-data-*"))
    assert kept == sorted(job.path.with_suffix(suffix).name for suffix in (".pt", ".json", ".weights.pt"))
    assert json.loads(job.path.with_suffix(".json").read_text())["ids"][0] == "tiny/hopper/expert-v0"


def test_only_estimators_saved_whole_for_this_data_and_budget_count_as_done(bench, tmp_path):
    """The driver must not take an existing .pt for done: estimators of an edited density budget, or saved by a
    job killed while W was computed (no W, no info), are trained again."""
    import dataclasses

    plan = _smoke_plan(bench, ["adr_upper_bound"], [0], tmp_path)
    (job,) = plan.density_jobs
    assert not _bench_density.density_is_current(job)
    _bench_density.train_density(job)
    assert _bench_density.density_is_current(job)
    edited = dataclasses.replace(job.profile, density_steps=job.profile.density_steps + 1)
    assert not _bench_density.density_is_current(dataclasses.replace(job, profile=edited))
    _bench_density._weights_path(job).unlink()  # a kill while W was being computed
    assert not _bench_density.density_is_current(job)
    submitted = []

    def execute(job):
        submitted.append(job.key)
        return _fake_execute(set())(job)

    _bench_exec.run_plan(plan, *_fake_workers(execute))
    assert submitted == [job.key, plan.runs[0].key]


def test_a_job_stopped_while_w_was_computed_computes_only_w_and_the_same_w(bench, tmp_path):
    """Estimators saved whole with their info, W not (a session ended while W was computed): the job runs again
    from the model as phase 1 left it, so it trains nothing and its W is the W of a job that was not stopped;
    estimators saved without their info are set aside, not trusted."""
    import torch

    (job,) = _smoke_plan(bench, ["adr_upper_bound"], [0], tmp_path).density_jobs
    phase1 = job.path.with_suffix(".phase1.zip")
    original_save_weights = _bench_density._save_weights

    def keep_phase1(job, weights):  # a copy of the phase-1 model, as a stop before W was saved would leave it
        shutil.copy(phase1, tmp_path / "phase1.zip")
        original_save_weights(job, weights)

    _bench_density._save_weights = keep_phase1
    try:
        assert _bench_density.train_density(job)["weights_only"] is False
    finally:
        _bench_density._save_weights = original_save_weights
    assert not phase1.exists()  # removed once W is saved
    weights_path = job.path.with_suffix(".weights.pt")
    uninterrupted = torch.load(weights_path, weights_only=True)["density_weights"]
    estimators = job.path.read_bytes()

    weights_path.unlink()
    shutil.copy(tmp_path / "phase1.zip", phase1)
    assert not _bench_density.density_is_current(job)
    result = _bench_density.train_density(job)
    assert result["weights_only"] is True and result["reused"] is False
    assert job.path.read_bytes() == estimators and not phase1.exists()
    assert torch.equal(torch.load(weights_path, weights_only=True)["density_weights"], uninterrupted)
    assert _bench_density.density_is_current(job) and _bench_density.train_density(job)["reused"] is True
    assert not list(job.path.parent.glob("*.other-data-*"))

    job.path.with_suffix(".json").unlink()  # estimators whose info was never written
    assert _bench_density.train_density(job)["weights_only"] is False
    assert len(list(job.path.parent.glob(f"{job.path.name}.other-data-*"))) == 1


def test_estimators_checkpoints_and_outputs_of_data_remade_under_the_same_id_are_not_reused(bench, tmp_path):
    """A dataset remade under its id (same sizes, one action changed): the estimators are trained anew, a
    checkpoint made on the old data is refused, and a rerun keeps the earlier run's action sample."""
    import dataclasses

    from sb3_adr.datasets import collect_episodes, write_dataset

    episodes = collect_episodes("Hopper-v5", None, n_transitions=600, seed=11)
    same = {"env_id": "Hopper-v5", "ref_min_score": HOPPER_REF[0], "ref_max_score": HOPPER_REF[1]}
    same.update(description="test", algorithm_name="random")
    write_dataset("tiny/hopper/remade-medium-v0", episodes, **same)
    (run,) = _smoke_plan(bench, ["adr_upper_bound"], [0], tmp_path).runs
    task = dataclasses.replace(run.task, dataset="tiny/hopper/remade-medium-v0")
    density = dataclasses.replace(run.density, task=task)
    run = dataclasses.replace(run, task=task, density=density)
    assert _bench_density.train_density(density)["reused"] is False
    assert _bench_worker.train_run(run, max_evaluations=1) is None  # killed after its first checkpoint

    episodes[0].actions[0, 0] = -episodes[0].actions[0, 0]
    write_dataset("tiny/hopper/remade-medium-v0", episodes, force=True, **same)
    assert _bench_density.train_density(density)["reused"] is False
    assert len(list(density.path.parent.glob(f"{density.path.name}.other-data-*"))) == 1
    with pytest.raises(RuntimeError, match="trained on other data"):
        _bench_worker.train_run(run)
    shutil.rmtree(tmp_path / "checkpoints" / run.key)
    record = _bench_worker.train_run(run)
    assert (
        record["dataset_fingerprint"]
        == json.loads(density.path.with_suffix(".json").read_text())["dataset_fingerprint"]
    )
    # Run again (its task named new data; run_all removed the finished run's checkpoint once recorded): the first
    # run's action sample and progress files are kept.
    shutil.rmtree(tmp_path / "checkpoints" / run.key)
    assert _bench_worker.train_run(run)["final_score"] == record["final_score"]
    assert len(list((tmp_path / "actions").glob(f"{run.key}.npz.earlier-*"))) == 1
    assert list((tmp_path / "logs" / run.key).glob("progress_0000000000.csv.earlier-*"))


def test_killed_run_resumes_from_its_checkpoint_with_identical_numbers(bench, first_run, tmp_path):
    plan = _smoke_plan(bench, ["adr_upper_bound"], [0], tmp_path)
    _bench_density.train_density(plan.density_jobs[0])
    # Simulate a kill after the first evaluation: the run stops with only its checkpoint written.
    assert _bench_worker.train_run(plan.runs[0], max_evaluations=1) is None
    checkpoint = _bench_io.latest_checkpoint(tmp_path / "checkpoints" / plan.runs[0].key)
    assert checkpoint.name == "step_0000000050"
    assert len(json.loads((checkpoint / "state.json").read_text())["evaluations"]) == 1
    assert run_all.main(_args(bench, tmp_path, "--algorithms", "adr_upper_bound")) == 0
    (resumed,) = _records(tmp_path)
    uninterrupted = next(r for r in _records(first_run) if r["algorithm"] == "adr_upper_bound")
    assert resumed["resumed"] == 1
    assert resumed["evaluations"] == uninterrupted["evaluations"]


def test_sigkilled_run_all_resumes_with_the_numbers_of_an_uninterrupted_run(bench, tmp_path):
    """A real ``kill -9`` of run_all.py and its workers mid-run (what ends every session's background jobs)."""
    import signal
    import subprocess
    import time

    config_dir = tmp_path / "configs"
    shutil.copytree(BENCH_DIR / "configs", config_dir)
    profiles = config_dir / "profiles.yaml"
    smoke = profiles.read_text().replace(
        "    updates: 200\n    eval_every: 50\n", "    updates: 3000\n    eval_every: 500\n"
    )
    assert smoke != profiles.read_text()
    profiles.write_text(smoke)  # long enough to be killed between its first checkpoint and its end
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    args = ["--algorithms", "bc_all", "--config-dir", str(config_dir)]
    command = [sys.executable, str(BENCH_DIR / "run_all.py"), *_args(bench, killed, *args)]
    process = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    key = _bench_plan.run_key("smoke", "tiny", "hopper-medium", "bc_all", 0)
    deadline = time.time() + 120
    while _bench_io.latest_checkpoint(killed / "checkpoints" / key) is None:
        assert process.poll() is None and time.time() < deadline, "run_all.py ended before its first checkpoint"
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert not (killed / "runs.jsonl").exists() or not _records(killed)  # killed before it finished
    assert run_all.main(_args(bench, killed, *args)) == 0
    assert run_all.main(_args(bench, straight, *args)) == 0
    (resumed,), (uninterrupted,) = _records(killed), _records(straight)
    assert resumed["resumed"] == 1 and uninterrupted["resumed"] == 0
    assert resumed["evaluations"] == uninterrupted["evaluations"]
    assert [update for update, _ in resumed["evaluations"]] == list(range(500, 3001, 500))


def test_stack_seeds_groups_each_task_and_algorithm_but_not_max_ade(bench):
    plan = _smoke_plan(bench, ["adr_upper_bound", "adr_max_ade", "bc_all"], [0, 2], "unused")
    units = _bench_plan.stack_seeds(plan.runs)
    groups = [unit for unit in units if isinstance(unit, _bench_plan.RunGroup)]
    assert sorted(group.runs[0].algorithm.name for group in groups) == ["adr_upper_bound", "bc_all"]
    assert all([run.seed for run in group.runs] == [0, 2] for group in groups)
    singles = [unit for unit in units if isinstance(unit, _bench_plan.RunJob)]
    assert sorted((run.algorithm.name, run.seed) for run in singles) == [("adr_max_ade", 0), ("adr_max_ade", 2)]
    assert len({run.density.key for group in groups for run in group.runs if run.density}) == 2  # a pair per seed


def test_stacked_seeds_give_the_records_of_separate_runs(bench, tmp_path):
    algorithms = ["adr_upper_bound", "bc_all"]
    separate, stacked = tmp_path / "separate", tmp_path / "stacked"
    assert run_all.main(_args(bench, separate, "--algorithms", *algorithms, "--seeds", "0", "2")) == 0
    # seed 0's upper-bound run was killed after one evaluation: the group levels it with seed 2, then stacks them
    plan = _smoke_plan(bench, ["adr_upper_bound"], [0], stacked)
    _bench_density.train_density(plan.density_jobs[0])
    assert _bench_worker.train_run(plan.runs[0], max_evaluations=1) is None
    args = _args(bench, stacked, "--algorithms", *algorithms, "--seeds", "0", "2", "--stack-seeds")
    assert run_all.main(args) == 0
    alone = {r["key"]: r for r in _records(separate)}
    together = {r["key"]: r for r in _records(stacked)}
    assert set(alone) == set(together) and len(alone) == 4
    for key, record in together.items():
        assert record["stacked_seeds"] == [0, 2] and record["settings_hash"] == alone[key]["settings_hash"]
        assert [u for u, _ in record["evaluations"]] == [u for u, _ in alone[key]["evaluations"]]
        # the same batches and gradients up to rounding: the same scores, to well within an episode's noise
        np.testing.assert_allclose(
            [s for _, s in record["evaluations"]], [s for _, s in alone[key]["evaluations"]], atol=0.5
        )
    assert together["smoke__tiny__hopper-medium__adr_upper_bound__s0"]["resumed"] == 1


def _scheduling_plan(bench, tmp_path):
    return _smoke_plan(bench, ["adr_upper_bound", "adr_weighted", "bc_all"], [0, 2], tmp_path)


def _fake_execute(failing: set[str]):
    """A stand-in worker: density jobs whose key is in ``failing`` raise; runs return a minimal record each."""

    def execute(job):
        if isinstance(job, _bench_plan.DensityJob):
            if job.key in failing:
                raise RuntimeError(f"estimators of {job.key} diverged")
            return {"key": job.key, "path": str(job.path)}
        runs = list(job.runs) if isinstance(job, _bench_plan.RunGroup) else [job]
        if any(r.key in failing for r in runs):
            raise FloatingPointError("non-finite loss")
        return [{"key": r.key} for r in runs]

    return execute


def _fake_workers(execute, executor=None, stack=False):
    """run_plan's executor, record callback and workers, all of them ``execute`` (in this process)."""
    executor = executor or _bench_exec.InlineExecutor()
    return executor, (lambda record: None), None, None, stack, execute, execute


@pytest.mark.parametrize("stack", [False, True])
def test_a_failed_estimator_pair_fails_only_the_runs_that_need_it(bench, tmp_path, stack):
    plan = _scheduling_plan(bench, tmp_path)
    failed_density = next(job.key for job in plan.density_jobs if job.seed == 0)
    outcome = _bench_exec.run_plan(plan, *_fake_workers(_fake_execute({failed_density}), stack=stack))
    recorded = sorted(r["key"] for r in outcome.records)
    # every seed-2 run and the BC run of seed 0 (no estimators) finish; seed 0's ADR runs fail with the reason
    assert recorded == sorted(run.key for run in plan.runs if run.seed == 2 or run.density is None)
    failed_runs = {run.key for run in plan.runs if run.seed == 0 and run.density is not None}
    assert set(outcome.failures) == failed_runs | {failed_density}
    assert all("diverged" in message for message in outcome.failures.values())


def test_the_estimator_pairs_are_trained_before_any_run_starts(bench, tmp_path):
    plan = _scheduling_plan(bench, tmp_path)
    started = []

    def execute(job):
        started.append(type(job).__name__)
        return _fake_execute(set())(job)

    _bench_exec.run_plan(plan, *_fake_workers(execute))
    assert started == ["DensityJob"] * len(plan.density_jobs) + ["RunJob"] * len(plan.runs)


def test_a_broken_pool_fails_what_it_cannot_start_instead_of_ending_with_a_traceback(bench, tmp_path):
    """A worker killed for memory breaks a ProcessPoolExecutor: the batch must end with its failures said (and the
    summary written by the caller), not with BrokenProcessPool raised out of run_plan."""
    from concurrent.futures import Executor
    from concurrent.futures.process import BrokenProcessPool

    plan = _scheduling_plan(bench, tmp_path)
    inline = _bench_exec.InlineExecutor()
    started = []

    class Breaking(Executor):
        def submit(self, fn, /, *args):
            if len(started) == 2:
                raise BrokenProcessPool("A child process terminated abruptly")
            started.append(args[0].key)
            return inline.submit(fn, *args)

    outcome = _bench_exec.run_plan(plan, *_fake_workers(_fake_execute(set()), Breaking()))
    assert len(outcome.records) + len(outcome.failures) >= len(plan.runs)
    assert outcome.failures and all("process pool broke" in m for m in outcome.failures.values())


def test_with_one_job_each_record_is_reported_before_the_next_job_runs():
    """--jobs 1 runs each job inside ``submit``: its record must be written then, not once the whole pass is done
    (a session cut off mid-pass would lose every finished record)."""
    events = []

    def job(name):
        events.append(f"run {name}")
        if name == "b":
            raise ValueError("no data")
        return name

    _bench_exec.map_jobs(
        _bench_exec.InlineExecutor(), job, ["a", "b", "c"], lambda j, result, error: events.append(f"done {j} {error}")
    )
    assert events == ["run a", "done a None", "run b", "done b ValueError: no data", "run c", "done c None"]


def test_a_failed_seed_group_is_run_seed_by_seed(bench, tmp_path):
    plan = _scheduling_plan(bench, tmp_path)
    bad_run = next(run.key for run in plan.runs if run.seed == 2 and run.algorithm.name == "adr_weighted")
    outcome = _bench_exec.run_plan(plan, *_fake_workers(_fake_execute({bad_run}), stack=True))
    assert sorted(r["key"] for r in outcome.records) == sorted(run.key for run in plan.runs if run.key != bad_run)
    assert list(outcome.failures) == [bad_run]
    assert list(outcome.unstacked) == ["smoke__tiny__hopper-medium__adr_weighted__stack-s0-s2"]


# ------------------------------------------------------------------------------------------------ one driver per --out
def test_a_second_driver_on_one_out_is_refused_naming_the_folder_and_the_pid(bench, tmp_path, capsys):
    """Two run_all processes on one --out would train the same runs: the second one stops, saying who holds it; a
    killed holder leaves no stale hold."""
    import subprocess
    import time

    holder = subprocess.Popen(
        [sys.executable, "-c", f"import sys, time; sys.path.insert(0, {str(BENCH_DIR)!r}); import _bench_io; "
         f"held = _bench_io.hold_folder({str(tmp_path)!r}); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        assert run_all.main(_args(bench, tmp_path, "--algorithms", "bc_demos")) == 2
        err = capsys.readouterr().err
        assert f"{tmp_path} is in use by another run_all.py (pid {holder.pid} on " in err and "another --out" in err
        assert not (tmp_path / "runs.jsonl").exists()
        assert run_all.main(_args(bench, tmp_path, "--algorithms", "bc_demos", "--dry-run")) == 0  # reads only
    finally:
        holder.kill()
        holder.wait()
    deadline = time.time() + 10
    while True:  # the kernel drops the lock with the process
        try:
            _bench_io.hold_folder(tmp_path).close()
            break
        except _bench_io.FolderInUse:
            assert time.time() < deadline, "the hold of a killed process was never released"
            time.sleep(0.1)


def test_append_survives_a_truncated_last_line(tmp_path):
    path = tmp_path / "runs.jsonl"
    _bench_io.append_record(path, {"key": "a", "final_score": 1.0})
    _bench_io.append_record(path, {"key": "b", "final_score": 2.0})
    text = path.read_bytes()
    path.write_bytes(text[: len(text) - 7])  # a kill in the middle of writing "b"
    with pytest.warns(UserWarning, match="last line"):
        assert [r["key"] for r in _bench_io.read_records(path)] == ["a"]
    _bench_io.append_record(path, {"key": "c", "final_score": 3.0})
    with pytest.warns(UserWarning, match="line 2"):
        assert [r["key"] for r in _bench_io.read_records(path)] == ["a", "c"]


def test_uncommitted_code_is_recorded_but_the_appended_results_file_is_not(tmp_path, monkeypatch):
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo = tmp_path / "repo"
    for name in ("sb3_adr/adr.py", "results/standard/runs.jsonl", "README.md"):
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        (repo / name).write_text("first\n")
    git = ["-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    monkeypatch.setattr(_bench_io, "REPO_ROOT", repo)
    assert _bench_io._git("init", "-q") is not None
    _bench_io._git("add", ".")
    assert _bench_io._git(*git, "commit", "-qm", "first") is not None
    (repo / "results/standard/runs.jsonl").write_text("first\n{}\n")  # what every finished run does
    (repo / "README.md").write_text("docs edited while the runs go on\n")
    assert _bench_io.git_changed_code() == []
    (repo / "sb3_adr/adr.py").write_text("changed\n")
    assert _bench_io.git_changed_code() == ["sb3_adr/adr.py"]


def test_a_record_names_the_commit_its_code_was_loaded_at(bench, tmp_path, monkeypatch):
    loaded_commit, _ = _bench_worker.LOADED_CODE
    monkeypatch.setattr(_bench_io, "_git", lambda *args: "f" * 40)  # the checkout gets a commit mid-batch
    assert run_all.main(_args(bench, tmp_path, "--algorithms", "bc_demos", "--seeds", "0")) == 0
    (record,) = _records(tmp_path)
    assert record["git_commit"] == loaded_commit != "f" * 40


# ------------------------------------------------------------------------------------------------ report
def test_report_writes_results_with_the_paper_beside_ours_and_figures(first_run, tmp_path):
    docs = tmp_path / "docs"
    args = ["--results", str(first_run / "runs.jsonl"), "--out", str(docs), "--reps", "200", "--tsne-points", "90"]
    assert report.main(args) == 0
    text = (docs / "results.md").read_text()
    assert "final score (mean of last 2 evals)" in text and "max over training (paper's protocol)" in text
    assert "69.0 ± 1.1" in text  # the paper's hopper-medium ADR number, beside adr_upper_bound
    assert "IQM [95% CI]" in text and "P(adr_upper_bound > bc_all (= adr_no_dwr))" in text
    assert "does **not** beat" in text or "on 1 of 1 tasks" in text
    assert "python benchmarks/run_all.py --profile smoke" in text and "CPUs" in text
    fingerprint = _records(first_run)[0]["dataset_fingerprint"]
    assert (
        "D^ = `tiny/hopper/medium-v0`, D* = the 2 best episodes of `tiny/hopper/expert-v0` "
        f"(fingerprints `{fingerprint}`" in text
    )
    for name in ("curves", "aggregate", "actions_tsne", "ood"):
        assert (docs / "img" / f"{name}_smoke__tiny.png").stat().st_size > 1000
    assert "the paper's OOD comparison" in text


def test_every_run_saves_its_actions_on_the_last_states_of_the_best_demonstration(first_run):
    """The OOD heatmap's data: the expert's and the policy's actions on the last 20 states of D*'s best episode,
    beside the random sample the t-SNE reads (whose size and MSE are unchanged)."""
    from sb3_adr.data import load_transitions

    expert = load_transitions(minari.load_dataset("tiny/hopper/expert-v0"), "demonstrations", top_k=2)
    best = int(np.argmax(expert.episode_returns))
    end = int(np.cumsum(expert.episode_lengths)[best])
    tail = expert.actions[end - min(20, int(expert.episode_lengths[best])) : end]
    for record in _records(first_run):
        actions = np.load(first_run / record["actions_file"])
        assert np.array_equal(actions["tail_expert_actions"], tail)
        assert actions["tail_policy_actions"].shape == tail.shape
        assert len(actions["policy_actions"]) == min(1000, len(expert))
        mse = np.mean(np.sum((actions["policy_actions"] - actions["expert_actions"]) ** 2, axis=-1))
        assert record["demo_action_mse"] == pytest.approx(float(mse))


def test_report_on_a_runs_jsonl_without_its_actions_files_says_why_the_figure_is_missing(first_run, tmp_path):
    shutil.copy(first_run / "runs.jsonl", tmp_path / "runs.jsonl")  # what a fresh clone has: runs.jsonl is committed
    docs = tmp_path / "docs"
    args = ["--results", str(tmp_path / "runs.jsonl"), "--out", str(docs), "--reps", "50", "--tsne-points", "90"]
    assert report.main(args) == 0
    text = (docs / "results.md").read_text()
    assert "Not drawn: it needs the ADR runs' actions files" in text and "actions_tsne" not in text
    assert (docs / "img" / "curves_smoke__tiny.png").is_file()


def test_report_without_adr_runs_draws_no_t_sne_and_claims_no_missing_files(first_run, tmp_path):
    bc_only = [r for r in _records(first_run) if r["algorithm"] == "bc_all"]
    for record in bc_only:
        _bench_io.append_record(tmp_path / "runs.jsonl", record)
    shutil.copytree(first_run / "actions", tmp_path / "actions")  # the files are there: BC runs write them too
    args = ["--results", str(tmp_path / "runs.jsonl"), "--out", str(tmp_path / "docs"), "--reps", "50"]
    assert report.main(args) == 0
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "Not drawn" not in text and "Figure 2 analogue" not in text


def test_report_help_shows_defaults_but_not_none(capsys):
    with pytest.raises(SystemExit):
        report.build_parser().parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: docs)" in text and "(default: None)" not in text


# ------------------------------------------------------------------------------------------------ backends
def test_process_pool_backend_runs_jobs_in_parallel_workers(bench, tmp_path):
    assert run_all.main(_args(bench, tmp_path, "--algorithms", "bc_all", "bc_demos", "--jobs", "2")) == 0
    records = _records(tmp_path)
    assert sorted(r["algorithm"] for r in records) == ["bc_all", "bc_demos"]
    assert os.getpid() not in {r["pid"] for r in records}


@pytest.mark.ray
def test_ray_backend_on_a_local_instance(bench, tmp_path):
    pytest.importorskip("ray")
    args = _args(bench, tmp_path, "--algorithms", "adr_upper_bound", "bc_all", "--backend", "ray", "--jobs", "2")
    assert run_all.main(args) == 0
    records = {r["algorithm"]: r for r in _records(tmp_path)}
    assert set(records) == {"adr_upper_bound", "bc_all"}
    assert len(records["adr_upper_bound"]["evaluations"]) == 4


@pytest.mark.ray
def test_ray_backend_joins_an_existing_cluster_by_address(bench, tmp_path):
    """--address: run_all.py as one more driver of a cluster another process started (here: this test's)."""
    import subprocess

    ray = pytest.importorskip("ray")
    cluster = ray.init(num_cpus=2, include_dashboard=False)
    try:
        address = cluster.address_info["gcs_address"]
        args = _args(bench, tmp_path, "--algorithms", "bc_all", "--backend", "ray", "--address", address)
        driver = subprocess.Popen(
            [sys.executable, str(BENCH_DIR / "run_all.py"), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        output = driver.communicate(timeout=600)[0].decode()
        assert driver.returncode == 0, output[-3000:]
        assert "Connecting to existing Ray cluster" in output  # not a local instance of its own
    finally:
        ray.shutdown()
    (record,) = _records(tmp_path)
    assert record["algorithm"] == "bc_all" and record["pid"] not in {os.getpid(), driver.pid}  # a cluster worker


@pytest.mark.parametrize("flag", [[], ["--no-progress"]])
def test_dataset_makers_show_progress_bars_unless_no_progress(bench, tmp_path, monkeypatch, flag):
    import sb3_adr.datasets.synthetic as synthetic

    calls = []
    monkeypatch.setattr(synthetic, "make_synthetic_datasets", lambda env_id, **kw: calls.append(kw["progress"]))
    suite = tmp_path / "made.yaml"
    suite.write_text(
        "suite: made\nmaker: synthetic\ndefaults: {domain: adroit, n_demos: 1}\ntasks:\n  door-made:\n"
        "    env_id: AdroitHandDoor-v1\n"
        "    made: {dataset: made/door/noisy-v0, demonstrations: made/door/scripted-v0}\n"
    )
    args = ["--profile", "smoke", "--source", "made", "--tasks", "door-*", "--suite-file", str(suite), *flag]
    assert run_all.main([*args, "--algorithms", "bc_all", "--out", str(tmp_path / "out")]) == 0
    assert calls == [not flag]  # the (stubbed) maker ran once; its datasets are still missing, so the task is skipped


@pytest.mark.slow
def test_adroit_task_records_the_success_rate(bench, tmp_path):
    from sb3_adr.datasets import collect_episodes, write_dataset

    episodes = collect_episodes("AdroitHandDoor-v1", None, n_episodes=2, seed=0)
    write_dataset("tiny/door/human-v0", episodes, env_id="AdroitHandDoor-v1", ref_min_score=-56.5, ref_max_score=2880.6)
    suite = tmp_path / "door.yaml"
    suite.write_text(
        "suite: tinydoor\ndefaults: {domain: adroit, n_demos: 1, success_rate: true}\ntasks:\n  door-human:\n"
        "    env_id: AdroitHandDoor-v1\n    tiny: {dataset: tiny/door/human-v0, demonstrations: tiny/door/human-v0}\n"
    )
    args = ["--profile", "smoke", "--source", "tiny", "--tasks", "door-*", "--suite-file", str(suite)]
    assert run_all.main([*args, "--algorithms", "bc_all", "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    (record,) = _records(tmp_path / "out")
    assert len(record["success_rates"]) == 4 and 0.0 <= record["final_success_rate"] <= 1.0


# ------------------------------------------------------------------------------------------------ oracle baselines
def test_export_for_the_oracle_is_adrs_d_with_rewards_and_episode_ends(bench, tmp_path):
    import minari
    from _bench_oracle import export_transitions

    from sb3_adr.data import load_transitions

    dataset, demonstrations = minari.load_dataset("tiny/hopper/medium-v0"), minari.load_dataset("tiny/hopper/expert-v0")
    rows = export_transitions(dataset, demonstrations, 2, tmp_path / "d.npz")
    data = np.load(tmp_path / "d.npz")
    adr_d = [load_transitions(dataset, "dataset"), load_transitions(demonstrations, "demonstrations", top_k=2)]
    assert rows == sum(len(part) for part in adr_d)
    np.testing.assert_array_equal(data["observations"], np.concatenate([p.observations for p in adr_d]))
    np.testing.assert_array_equal(data["actions"], np.concatenate([p.actions for p in adr_d]))
    # One end per episode, on its last row: a terminal where Minari says terminated, else a timeout.
    episodes = list(dataset.iterate_episodes())
    top = sorted(demonstrations.iterate_episodes(), key=lambda e: -float(np.sum(e.rewards, dtype=np.float64)))[:2]
    top.sort(key=lambda e: e.id)
    ends = np.cumsum([len(e.actions) for e in episodes + top]) - 1
    np.testing.assert_array_equal(np.flatnonzero(data["terminals"] + data["timeouts"]), ends)
    np.testing.assert_array_equal(data["terminals"][ends], [float(e.terminations[-1]) for e in episodes + top])
    np.testing.assert_allclose(data["rewards"], np.concatenate([e.rewards for e in episodes + top]), rtol=1e-6)


def test_oracle_export_is_remade_when_its_dataset_changes_and_other_settings_are_refused(bench, tmp_path):
    import minari
    from _bench_oracle import _check_settings, _export_is_current, export_transitions

    dataset, demonstrations = minari.load_dataset("tiny/hopper/medium-v0"), minari.load_dataset("tiny/hopper/expert-v0")
    export_transitions(dataset, demonstrations, 2, tmp_path / "d.npz")
    assert _export_is_current(tmp_path / "d.npz", dataset, demonstrations, 2)
    assert not _export_is_current(tmp_path / "d.npz", dataset, demonstrations, 1)
    assert not _export_is_current(tmp_path / "d.npz", demonstrations, demonstrations, 2)
    # Remade under the same id with the same sizes (one action changed): the export is stale.
    from sb3_adr.datasets import collect_episodes, write_dataset

    episodes = collect_episodes("Hopper-v5", None, n_transitions=200, seed=3)
    same = {"env_id": "Hopper-v5", "description": "test", "algorithm_name": "random"}
    original = write_dataset("tiny/hopper/remade-v0", episodes, **same)
    export_transitions(original, demonstrations, 2, tmp_path / "r.npz")
    episodes[0].actions[0, 0] += 0.5
    remade = write_dataset("tiny/hopper/remade-v0", episodes, force=True, **same)
    assert remade.total_steps == original.total_steps
    assert not _export_is_current(tmp_path / "r.npz", remade, demonstrations, 2)
    (job,) = _smoke_plan(bench, ["iql_oracle"], [0], tmp_path).runs
    _check_settings(tmp_path, job)
    other = _bench_plan.RunJob(**{**job.__dict__, "settings_hash": "0" * 12})
    with pytest.raises(RuntimeError, match="other settings"):
        _check_settings(tmp_path, other)


def test_an_oracle_checkpoint_trained_on_data_remade_since_is_refused(bench, tmp_path):
    """d3rlpy would resume the old model on the new export, mixing two datasets in one run's evaluations."""
    import minari
    from _bench_oracle import oracle_unavailable, run_oracle

    if oracle_unavailable():
        pytest.skip(f"no oracle environment: {oracle_unavailable()}")
    (job,) = _smoke_plan(bench, ["iql_oracle"], [0], tmp_path).runs
    folder = tmp_path / "checkpoints" / job.key
    folder.mkdir(parents=True)
    (folder / "state.json").write_text("{}")  # a run resumed from here trained on an export that is stale now
    dataset, demonstrations = minari.load_dataset(job.task.dataset), minari.load_dataset(job.task.demonstrations)
    with pytest.raises(RuntimeError, match="holds a checkpoint trained on other data"):
        run_oracle(job, dataset, demonstrations, None, (0.0, 1.0), [], np.zeros((1, 11)), log=None)


def test_seeds_named_twice_run_once_and_address_needs_the_ray_backend(bench, capsys):
    config = _bench_config.load_config(extra_suites=[bench["suite"]])
    plan, _, _ = _bench_plan.select_plan(
        config, "smoke", source="tiny", tasks=["hopper-*"], algorithms=["bc_all"], seeds=[0, 0, 2]
    )
    assert [run.seed for run in plan.runs] == [0, 2]
    assert run_all.main(["--profile", "smoke", "--address", "auto", "--dry-run"]) == 2
    assert "pass --backend ray with it" in capsys.readouterr().err


def test_sigterm_stops_run_all_as_ctrl_c_does(monkeypatch):
    """`kill PID` of a background run_all must end its runs (each resumes from its checkpoint), not orphan them."""
    import signal

    before = signal.getsignal(signal.SIGTERM)

    def terminated(argv):
        os.kill(os.getpid(), signal.SIGTERM)
        return 0

    monkeypatch.setattr(run_all, "_main", terminated)
    with pytest.raises(KeyboardInterrupt):
        run_all.main([])
    assert signal.getsignal(signal.SIGTERM) is before


def test_an_interrupted_pool_stops_its_workers_instead_of_waiting_for_them():
    import time

    executor = _bench_exec.process_pool(1)
    future = executor.submit(time.sleep, 60)
    while not executor._processes or not future.running():
        time.sleep(0.1)
    workers = list(executor._processes.values())
    deadline = time.time() + 15  # the job sleeps 60 s: only a stopped worker is gone by then
    _bench_exec.shutdown(executor, interrupted=True)
    # Poll instead of joining once: the pool's manager thread reaps the stopped workers too, and a worker it has
    # reaped but whose exit code it has not yet stored reads as alive here (a join returns at once, ECHILD).
    while any(worker.is_alive() for worker in workers) and time.time() < deadline:
        time.sleep(0.05)
    assert not any(worker.is_alive() for worker in workers)


def test_oracle_runs_only_on_their_domains_never_stacked_and_keep_adr_hashes(bench):
    config = _bench_config.load_config(extra_suites=[bench["suite"]])
    tasks = _bench_config.select_tasks(config, "tiny", ["hopper-*"]) + _bench_config.select_tasks(
        config, "synthetic", ["door-synthetic"]
    )
    algorithms = _bench_config.resolve_algorithms(config, ["adr_upper_bound", "iql_oracle", "cql_oracle"])
    plan = _bench_plan.make_plan(tasks, algorithms, [0, 2], config.profiles["smoke"], "unused")
    oracle_runs = [r for r in plan.runs if r.algorithm.engine == "d3rlpy"]
    tasks_of = {
        name: {r.task.name for r in oracle_runs if r.algorithm.name == f"{name}_oracle"} for name in ("iql", "cql")
    }
    assert tasks_of == {"iql": {"hopper-medium", "door-synthetic"}, "cql": {"hopper-medium"}}  # algorithms.yaml
    assert len(oracle_runs) == 6
    assert all(r.density is None for r in oracle_runs)
    assert all(isinstance(u, _bench_plan.RunJob) for u in _bench_plan.stack_seeds(oracle_runs))
    hopper_seed0 = [r for r in oracle_runs if r.seed == 0 and r.task.name == "hopper-medium"]
    assert len({r.settings_hash for r in hopper_seed0}) == 2  # IQL and CQL differ
    adr = next(r for r in plan.runs if r.algorithm.name == "adr_upper_bound" and r.seed == 0)
    # The hash of an ADR run is what it was before the oracle existed (finished runs stay finished).
    import hashlib

    settings = {
        "task": [adr.task.env_id, adr.task.dataset, adr.task.demonstrations, adr.task.n_demos, adr.task.reference],
        "algorithm": ["upper_bound", 1.0, "all"],
        "seed": 0,
        "budget": config.profiles["smoke"].budget(),
    }
    assert adr.settings_hash == hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]


def test_oracle_runs_are_skipped_with_the_fix_when_their_environment_is_missing(bench, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SB3_ADR_ORACLE_PYTHON", str(tmp_path / "nowhere" / "python"))
    assert run_all.main(_args(bench, tmp_path, "--algorithms", "iql_oracle", "bc_demos")) == 0
    assert (
        "skipping iql_oracle: " in capsys.readouterr().out
        and "make oracle-venv"
        in run_all.drop_unavailable_oracles(_smoke_plan(bench, ["iql_oracle"], [0], tmp_path))[1]["iql_oracle"]
    )
    assert [r["algorithm"] for r in _records(tmp_path)] == ["bc_demos"]


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("{engine: d3rlpy, domains: [gym_mujoco], engine_kwargs: {}}", "engine_kwargs.algorithm"),
        ("{engine: d3rlpy, engine_kwargs: {algorithm: iql}}", "domains"),
        ("{engine: d3rlpy, domains: [kitchen], engine_kwargs: {algorithm: iql}}", "domains"),
        ("{engine: torchrl}", "engine"),
    ],
)
def test_a_malformed_oracle_entry_is_a_config_error_naming_the_setting(tmp_path, entry, message):
    (tmp_path / "algorithms.yaml").write_text(f"iql_oracle: {entry}\n")
    with pytest.raises(_bench_config.ConfigError, match=message):
        _bench_config._read_algorithms(tmp_path / "algorithms.yaml")


needs_oracle_env = pytest.mark.skipif(
    not Path(os.environ.get("SB3_ADR_ORACLE_PYTHON") or BENCH_DIR.parent / ".venv-oracle/bin/python").exists(),
    reason="the oracle environment is missing: `make oracle-venv` (make test makes it)",
)


@needs_oracle_env
def test_the_oracles_hyperparameters_are_valid_d3rlpy_settings():
    import subprocess

    from _bench_oracle import oracle_python

    config = _bench_config.load_config()
    for name in ("iql_oracle", "cql_oracle"):
        kwargs = dict(config.algorithms[name].engine_kwargs)
        algorithm = kwargs.pop("algorithm")
        code = (
            "import json, sys, oracle_d3rlpy; "
            "print(type(oracle_d3rlpy.make_algo(sys.argv[1], json.loads(sys.argv[2]), 10)).__name__)"
        )
        command = [str(oracle_python()), "-c", code, algorithm, json.dumps(kwargs)]
        out = subprocess.run(command, cwd=BENCH_DIR, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.strip() == algorithm.upper()


@needs_oracle_env
def test_iql_oracle_trains_resumes_exactly_and_records_like_every_algorithm(bench, first_run, tmp_path):
    plan = _smoke_plan(bench, ["iql_oracle"], [0], tmp_path)
    # A kill after two evaluations: the subprocess stops with its checkpoint written.
    assert _bench_worker.train_run(plan.runs[0], max_evaluations=2) is None
    state = json.loads((tmp_path / "checkpoints" / plan.runs[0].key / "state.json").read_text())
    assert [e["update"] for e in state["evaluations"]] == [50, 100] and state["checkpoint"] == "step_0000000100"
    assert run_all.main(_args(bench, tmp_path, "--algorithms", "iql_oracle")) == 0
    (record,) = _records(tmp_path)
    assert record["algorithm"] == "iql_oracle" and record["engine"] == "d3rlpy" and record["resumed"] == 1
    assert [u for u, _ in record["evaluations"]] == [50, 100, 150, 200]
    assert record["evaluations"][:2] == [[e["update"], e["score"]] for e in state["evaluations"]]
    straight = tmp_path / "straight"
    assert run_all.main(_args(bench, straight, "--algorithms", "iql_oracle")) == 0
    (uninterrupted,) = _records(straight)
    assert uninterrupted["resumed"] == 0
    assert record["evaluations"] == uninterrupted["evaluations"]  # weights, optimiser and random streams restored
    assert record["final_score"] == pytest.approx(np.mean([s for _, s in record["evaluations"][-2:]]))
    assert record["objective"] is None and record["engine_kwargs"]["algorithm"] == "iql"
    assert (tmp_path / record["actions_file"]).exists() and np.isfinite(record["demo_action_mse"])
    # The report shows it in the tables, as context, and keeps it out of the aggregates.
    combined = tmp_path / "combined" / "runs.jsonl"
    for folder in (first_run, tmp_path):  # the action samples the report's t-SNE reads
        shutil.copytree(folder / "actions", combined.parent / "actions", dirs_exist_ok=True)
    for r in [*_records(first_run), record]:
        _bench_io.append_record(combined, r)
    docs = tmp_path / "docs"
    assert report.main(["--results", str(combined), "--out", str(docs), "--reps", "50", "--tsne-points", "90"]) == 0
    text = (docs / "results.md").read_text()
    assert "| iql_oracle |" in text.split("### Aggregates")[0] and "**true rewards**" in text
    assert "`iql_oracle` (oracle: true rewards)" in text
    assert "| iql_oracle |" not in text.split("### Aggregates")[1].split("### Learning curves")[0]


@needs_oracle_env
def test_iql_oracle_on_adroit_is_evaluated_here_from_its_exported_policies(bench, tmp_path):
    """The oracle environment cannot make Adroit's envs: it saves its policy at every evaluation point and this
    process evaluates it, success rates included; a run stopped before the end resumes to the same numbers."""
    import dataclasses

    from _bench_data import episode_seeds, evaluate, resolve
    from _bench_oracle import ExportedPolicy

    from sb3_adr.datasets import collect_episodes, write_dataset

    episodes = collect_episodes("AdroitHandDoor-v1", None, n_episodes=2, seed=0)
    write_dataset(
        "tiny/door/oracle-v0", episodes, env_id="AdroitHandDoor-v1", ref_min_score=-56.5, ref_max_score=2880.6
    )
    suite = tmp_path / "door.yaml"
    suite.write_text(
        "suite: tinydoor\ndefaults: {domain: adroit, n_demos: 1, success_rate: true}\ntasks:\n  door-human:\n"
        "    env_id: AdroitHandDoor-v1\n    tiny: {dataset: tiny/door/oracle-v0, demonstrations: tiny/door/oracle-v0}\n"
    )
    config = _bench_config.load_config(extra_suites=[str(suite)])
    (task,) = _bench_config.select_tasks(config, "tiny", ["door-*"])
    algorithms = _bench_config.resolve_algorithms(config, ["iql_oracle"])
    profile = dataclasses.replace(config.profiles["smoke"], eval_episodes=1)
    (run,) = _bench_plan.make_plan([task], algorithms, [0], profile, tmp_path / "stopped").runs
    assert _bench_worker.train_run(run, max_evaluations=2) is None  # stopped after two evaluation points
    folder = tmp_path / "stopped" / "checkpoints" / run.key
    assert sorted(p.name for p in (folder / "policies").iterdir()) == ["update_0000000050.pt", "update_0000000100.pt"]
    record = _bench_worker.train_run(run)
    assert record["resumed"] == 1 and [u for u, _ in record["evaluations"]] == [50, 100, 150, 200]
    assert [u for u, _ in record["success_rates"]] == [50, 100, 150, 200] and 0 <= record["final_success_rate"] <= 1
    (straight,) = _bench_plan.make_plan([task], algorithms, [0], profile, tmp_path / "straight").runs
    uninterrupted = _bench_worker.train_run(straight)
    assert record["evaluations"] == uninterrupted["evaluations"] and record["evaluation_returns"] == uninterrupted[
        "evaluation_returns"]  # fmt: skip
    # The scores are this process's episodes of the exported policy: the same episodes here give the same return.
    _, _, env = resolve(task)
    last = ExportedPolicy(folder / "policies" / "update_0000000200.pt")
    again = evaluate(last, env, task, tuple(record["reference"]), episode_seeds(0, 3, profile.eval_episodes))
    env.close()
    assert again["return"] == record["evaluation_returns"][-1][1]


def test_benchmark_files_overwritten_in_place_keep_their_permissions(tmp_path):
    """results.md / summary.md are rewritten by every report: a mode the user gave them must survive."""
    path = tmp_path / "results.md"
    _bench_io.atomic_write_text(path, "first")
    os.chmod(path, 0o640)
    _bench_io.atomic_write_text(path, "second")
    assert path.read_text() == "second"
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["results.md"]  # no temporary file left beside it


# ------------------------------------------------------------------------------------------------ what "beyond" needs
REPO = BENCH_DIR.parent


@pytest.mark.parametrize("profile", ["standard", "quick"])
def test_the_committed_records_have_the_keys_and_settings_hashes_the_planner_computes(profile):
    """A changed hash or key would make every finished run look unfinished (or edited): each committed record on
    its task's current data must carry a key the planner plans and its settings hash. A task still running (its
    runs resume) may have fewer records than runs; the Gym-MuJoCo tasks of `standard` are complete (384)."""
    config = _bench_config.load_config()
    records = _bench_io.read_records(REPO / "results" / profile / "runs.jsonl")
    plan, _, _ = _bench_plan.select_plan(config, profile)
    planned = {run.key: run for run in plan.runs}
    tasks = {run.task.name: run.task for run in plan.runs}
    on_current_data = [
        r for r in records if r["task"] in tasks and _bench_plan.recorded_on_current_data(r, tasks[r["task"]])
    ]
    assert {r["key"] for r in on_current_data} <= set(planned)  # no record under a key the planner no longer makes
    current = [r for r in on_current_data if r["key"] in planned]
    if profile == "standard":
        gym_mujoco = {key for key, run in planned.items() if run.task.domain == "gym_mujoco"}
        assert gym_mujoco <= {r["key"] for r in current} and len(gym_mujoco) == 384
    assert all(r["settings_hash"] == planned[r["key"]].settings_hash for r in current)
    assert all(r["budget"] == planned[r["key"]].profile.budget() for r in current)


def test_a_profiles_n_demos_list_runs_each_value_and_suffixes_only_the_non_default_keys(bench):
    import dataclasses

    default = _smoke_plan(bench, ["adr_upper_bound", "bc_all"], [0], "unused")
    config = _bench_config.load_config(extra_suites=[bench["suite"]])
    profile = dataclasses.replace(config.profiles["smoke"], n_demos=(2, 1))  # the tiny suite's default is 2
    assert profile.budget() == config.profiles["smoke"].budget()  # n_demos is the task's, not the budget's
    tasks = _bench_config.select_tasks(config, "tiny", ["hopper-*"])
    algorithms = _bench_config.resolve_algorithms(config, ["adr_upper_bound", "bc_all"])
    plan = _bench_plan.make_plan(tasks, algorithms, [0, 2], profile, "unused")
    by_key = {run.key: run for run in plan.runs}
    for run in default.runs:  # the default's keys and hashes do not change
        assert by_key[run.key].settings_hash == run.settings_hash and by_key[run.key].task.n_demos == 2
        one = by_key[f"{run.key}__d1"]
        assert one.task.n_demos == 1 and one.settings_hash != run.settings_hash
    assert len(plan.runs) == 8 and len({job.key for job in plan.density_jobs}) == 4
    assert {job.task.n_demos for job in plan.density_jobs} == {1, 2}
    groups = [u for u in _bench_plan.stack_seeds(plan.runs) if isinstance(u, _bench_plan.RunGroup)]
    assert sorted(g.key for g in groups if g.runs[0].algorithm.name == "bc_all") == [
        "smoke__tiny__hopper-medium__bc_all__stack-s0-s2",
        "smoke__tiny__hopper-medium__bc_all__stack-s0-s2__d1",
    ]
    assert _bench_config._n_demos(5) == (5,) and _bench_config._n_demos(None) is None


def test_a_profiles_noise_grid_runs_noisy_demonstrations_under_their_own_keys_and_rows(bench, tmp_path):
    """The robustness study: ``demonstrations_action_noise: [0, w]`` adds runs ``__w<w>`` whose model perturbs
    D*'s actions, with their own estimators; the w = 0 runs keep the default's keys and hashes."""
    import dataclasses

    default = _smoke_plan(bench, ["adr_upper_bound", "bc_demos"], [0], tmp_path)
    config = _bench_config.load_config(extra_suites=[bench["suite"]])
    profile = dataclasses.replace(config.profiles["smoke"], demonstrations_action_noise=(0.0, 0.3))
    assert profile.budget() == config.profiles["smoke"].budget()
    tasks = _bench_config.select_tasks(config, "tiny", ["hopper-*"])
    algorithms = _bench_config.resolve_algorithms(config, ["adr_upper_bound", "bc_demos"])
    plan = _bench_plan.make_plan(tasks, algorithms, [0], profile, tmp_path)
    by_key = {run.key: run for run in plan.runs}
    for run in default.runs:
        assert by_key[run.key].settings_hash == run.settings_hash
        noisy = by_key[f"{run.key}__w0.3"]
        assert noisy.task.demonstrations_action_noise == 0.3 and noisy.settings_hash != run.settings_hash
    assert sorted(job.key.endswith("__w0.3") for job in plan.density_jobs) == [False, True]
    two_seeds = _bench_plan.make_plan(tasks, algorithms, [0, 2], profile, tmp_path)
    units = _bench_plan.stack_seeds(two_seeds.runs)  # each seed draws its own noise: noisy seeds never stack
    stacked = [u for u in units if isinstance(u, _bench_plan.RunGroup)]
    assert stacked and not any(u.runs[0].task.demonstrations_action_noise for u in stacked)
    assert sum(not isinstance(u, _bench_plan.RunGroup) for u in units) == 4  # 2 algorithms x 2 seeds at w = 0.3
    oracle = dataclasses.replace(algorithms[0], name="an_oracle", engine="d3rlpy")
    oracle_plan = _bench_plan.make_plan(tasks, [oracle], [0], profile, tmp_path)
    assert [run.task.demonstrations_action_noise for run in oracle_plan.runs] == [0.0]  # it reads the clean data
    job = by_key["smoke__tiny__hopper-medium__bc_demos__s0__w0.3"]
    dataset, demonstrations, env = _bench_data.resolve(job.task)
    model = _bench_data.new_model(job, dataset, demonstrations, env, "unweighted", "demonstrations")
    assert model.demonstrations_action_noise == 0.3  # the run's model perturbs D*, not only its record
    record = _bench_worker.train_run(job)
    assert record["demonstrations_action_noise"] == 0.3
    (labelled,) = report.records.label_tasks([record])
    assert labelled["task"] == "hopper-medium__w0.3"
    for bad in ([0.1, -0.3], [0.1234567, 0.1234568], [float("inf")], [None]):
        with pytest.raises(_bench_config.ConfigError, match="demonstrations_action_noise"):
            _bench_config._noise_grid(bad)
    algorithms_file = tmp_path / "algorithms.yaml"
    algorithms_file.write_text(
        "noisy_bc:\n  objective: unweighted\n  model_kwargs: {demonstrations_action_noise: 0.3}\n"
    )
    with pytest.raises(_bench_config.ConfigError, match="a profile's grid"):
        _bench_config._read_algorithms(algorithms_file)
    # the report: the noisy run gets its own row and the robustness figure, beside the clean run of the same task
    clean = _bench_worker.train_run(by_key["smoke__tiny__hopper-medium__bc_demos__s0"])
    (tmp_path / "runs.jsonl").write_text(json.dumps(clean) + "\n" + json.dumps(record) + "\n")
    docs = tmp_path / "docs"
    assert report.main(["--results", str(tmp_path / "runs.jsonl"), "--out", str(docs), "--reps", "50"]) == 0
    text = (docs / "results.md").read_text()
    assert "| hopper-medium__w0.3 |" in text and "Robustness to noise on the demonstrations' actions" in text
    assert (docs / "img" / "noise_smoke__tiny.png").stat().st_size > 1000
    assert report.figures.noise_levels({"t": {}, "t__w0.3": {}, "u": {}}) == {"t": {0.0: "t", 0.3: "t__w0.3"}}


def test_model_kwargs_enter_the_hash_always_and_the_density_key_only_when_they_change_the_estimators(bench, tmp_path):
    import dataclasses

    (run,) = _smoke_plan(bench, ["adr_upper_bound"], [0], tmp_path).runs
    anchored = dataclasses.replace(run.algorithm, name="adr_anchor", model_kwargs={"weight_temperature": 2.0})
    assert _bench_plan.settings_hash(run.task, dataclasses.replace(anchored, model_kwargs={}), 0, run.profile) == (
        run.settings_hash
    )
    (other,) = _bench_plan.make_plan([run.task], [anchored], [0], run.profile, tmp_path).runs
    assert other.settings_hash != run.settings_hash
    assert other.density.key == run.density.key  # a temperature of phase 3 shares the task's estimators
    bigger = dataclasses.replace(anchored, model_kwargs={"weight_temperature": 2.0, "density_kwargs": {"beta": 1.0}})
    (own,) = _bench_plan.make_plan([run.task], [bigger], [0], run.profile, tmp_path).runs
    assert own.density.key.startswith(f"{run.density.key}__k") and own.density.model_kwargs == {
        "density_kwargs": {"beta": 1.0}
    }
    assert _bench_worker._algorithm_settings(anchored)["model_kwargs"] == {"weight_temperature": 2.0}
    assert "model_kwargs" not in _bench_worker._algorithm_settings(run.algorithm)
    (tmp_path / "algorithms.yaml").write_text("a: {objective: upper_bound, model_kwargs: {anchor_weight: 1.0}}\n")
    assert _bench_config._read_algorithms(tmp_path / "algorithms.yaml")["a"].model_kwargs == {"anchor_weight": 1.0}


def test_weight_statistics_and_state_distances_are_recorded(bench, tmp_path, monkeypatch):
    from sb3_adr import ADR, selection

    seen = []

    def distance(rollout_states: np.ndarray, demo_states: np.ndarray, seed: int = 0) -> float:
        seen.append((rollout_states.shape, demo_states.shape))
        return float(len(rollout_states))

    monkeypatch.setattr(selection, "rollout_state_distance", distance)
    monkeypatch.setattr(ADR, "weight_statistics", lambda self: {"mean": 1.5})
    (run,) = _smoke_plan(bench, ["bc_demos"], [0], tmp_path).runs
    record = _bench_worker.train_run(run)
    assert record["weight_statistics"] == {"mean": 1.5}
    assert [update for update, _ in record["state_distance"]] == [50, 100, 150, 200]
    assert all(distance > 0 for _, distance in record["state_distance"])
    n_demo_states = sum(len(e.observations) - 1 for e in _top_episodes("tiny/hopper/expert-v0", 2))
    assert {demo for _, demo in seen} == {(n_demo_states, 11)}  # D*: all the states of the 2 best episodes
    stacked = _bench_worker.train_group(
        _bench_plan.RunGroup(tuple(_smoke_plan(bench, ["bc_all"], [0, 2], tmp_path).runs))
    )
    assert all(len(r["state_distance"]) == 4 and r["weight_statistics"] == {"mean": 1.5} for r in stacked)


def _top_episodes(dataset_id: str, k: int):
    import minari

    episodes = list(minari.load_dataset(dataset_id).iterate_episodes())
    return sorted(episodes, key=lambda e: -float(np.sum(e.rewards, dtype=np.float64)))[:k]


def test_every_adr_record_carries_its_weight_statistics_and_state_distances(first_run):
    """(``ADR.weight_statistics`` and ``sb3_adr.selection.rollout_state_distance``, one distance per evaluation.)"""
    for record in _records(first_run):
        assert isinstance(record["weight_statistics"], dict)
        assert len(record["state_distance"]) == len(record["evaluations"])


def test_a_profile_with_two_d_star_sizes_runs_and_records_both_and_a_rerun_finds_them(bench, tmp_path, capsys):
    config_dir = tmp_path / "configs"
    shutil.copytree(BENCH_DIR / "configs", config_dir)
    profiles = config_dir / "profiles.yaml"
    text = profiles.read_text()
    assert text.count("    log_interval: 100\n") == 1
    profiles.write_text(text.replace("    log_interval: 100\n", "    log_interval: 100\n    n_demos: [2, 1]\n"))
    args = _args(bench, tmp_path / "out", "--algorithms", "bc_demos", "--config-dir", str(config_dir))
    assert run_all.main(args) == 0
    records = _records(tmp_path / "out")
    key = _bench_plan.run_key("smoke", "tiny", "hopper-medium", "bc_demos", 0)
    assert sorted((r["key"], r["n_demos"]) for r in records) == [(key, 2), (f"{key}__d1", 1)]
    assert "| hopper-medium__d1 | bc_demos |" in (tmp_path / "out" / "summary.md").read_text()
    capsys.readouterr()
    assert run_all.main(args) == 0
    assert "0 runs to do, 2 already finished" in capsys.readouterr().out


def test_the_beyond_algorithms_run_stacked_where_they_can_and_report_against_the_selected_bc(bench, tmp_path):
    """bc_demos_own, the anchored candidates, ISW-BC and DWBC through run_all (all stacked seeds), then the report's
    "beyond the paper" section: each run records its model_kwargs, weight statistics and state distances."""
    algorithms = ["bc_all", "bc_demos", "bc_demos_own", *report.beyond.ANCHORED_CANDIDATES, "iswbc", "dwbc"]
    plan = _smoke_plan(bench, algorithms, [0, 2], tmp_path)
    units = _bench_plan.stack_seeds(plan.runs)
    assert all(isinstance(unit, _bench_plan.RunGroup) for unit in units)  # DWBC too: its discriminators stack
    by_name = {run.algorithm.name: run for run in plan.runs if run.seed == 0}
    assert by_name["iswbc"].density is None and by_name["dwbc"].density is None
    assert by_name["anchored_t05"].density is by_name["anchored_t2"].density  # the candidates share estimators
    out = tmp_path / "out"
    assert run_all.main(_args(bench, out, "--algorithms", *algorithms, "--seeds", "0", "2", "--stack-seeds")) == 0
    records = {(r["algorithm"], r["seed"]): r for r in _records(out)}
    assert len(records) == 2 * len(algorithms)
    assert records[("anchored_t1", 0)]["model_kwargs"] == {"weight_temperature": 1.0, "auxiliary_weight": 1.0}
    assert records[("bc_demos_own", 2)]["model_kwargs"] == {"observation_statistics": "demonstrations"}
    assert 0 < records[("anchored_t1", 0)]["weight_statistics"]["demonstrations_share"] <= 1
    assert records[("dwbc", 2)]["stacked_seeds"] == [0, 2]
    assert 0.1 <= records[("dwbc", 2)]["weight_statistics"]["discriminator_mean_on_dataset"] <= 0.9
    assert all(len(r["state_distance"]) == len(r["evaluations"]) for r in records.values())
    folder = tmp_path / "report"
    assert report.main(["--results", str(out / "runs.jsonl"), "--out", str(folder), "--reps", "50"]) == 0
    text = (folder / "results.md").read_text()
    assert "## Beyond the paper: against the stronger BC on D*" in text and "| anchored_selected |" in text


def test_weight_ranking_reads_the_saved_estimators_and_weights_of_a_run(first_run):
    """benchmarks/tools/weight_ranking.py: the episodes of D^ ranked by the W the density job saved (not recomputed)."""
    import minari

    (path,) = [p for p in (first_run / "density").glob("*.pt") if not p.name.endswith(".weights.pt")]
    row = weight_ranking.ranking(path)
    assert row["episodes"] == minari.load_dataset("tiny/hopper/medium-v0").total_episodes > 1
    assert row["n_demos"] == json.loads(path.with_suffix(".json").read_text())["ids"][2]
    assert -1.0 <= row["rank_correlation"] <= 1.0
    weights_file = path.with_suffix(".weights.pt")
    saved = weights_file.read_bytes()
    try:
        weights_file.write_bytes(b"")  # W is read from the file: a broken one fails, it is not recomputed
        with pytest.raises((EOFError, RuntimeError)):
            weight_ranking.ranking(path)
    finally:
        weights_file.write_bytes(saved)


def test_weight_ranking_lists_only_the_pairs_asked_for(first_run, capsys):
    """``--pairs GLOB``: one task's rows, without loading the others' data."""
    (path,) = [p for p in (first_run / "density").glob("*.pt") if not p.name.endswith(".weights.pt")]
    weight_ranking.main([str(first_run), "--markdown", "--pairs", "*no-such-task*"])
    assert len(capsys.readouterr().out.splitlines()) == 2  # the header only
    weight_ranking.main([str(first_run), "--markdown", "--pairs", f"*{path.stem}"])
    (row,) = capsys.readouterr().out.splitlines()[2:]
    assert row.startswith(f"| {path.stem} |")


def test_warm_start_curves_records_every_variant_once_and_resumes(bench, tmp_path):
    """benchmarks/tools/warm_start_curves.py: TD3 from scratch, warm-started, and warm-started with the critic remedy,
    each a curve from step 0; a rerun skips what is recorded; the plot is drawn from the records."""
    out = tmp_path / "runs.jsonl"
    argv = ["--tasks", "hopper-medium", "--source", "tiny", "--suite-file", bench["suite"], "--seeds", "0",
            "--imitation-updates", "20", "--critic-steps", "5", "--steps", "100", "--eval-every", "50",
            "--eval-episodes", "1", "--dip-window", "50", "--out", str(out)]  # fmt: skip
    assert warm_start_curves.main(argv) == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["variant"] for r in records] == ["scratch", "bc_demos", "bc_demos+critic"]
    for record in records:
        assert [step for step, _ in record["curve"]] == [0, 50, 100]
        assert record["dip"] == record["curve"][1][1] - record["curve"][0][1]
    assert warm_start_curves.main(argv) == 0 and len(out.read_text().splitlines()) == 3
    figure = tmp_path / "curves.png"
    assert warm_start_curves.main(["--plot", str(out), "--figure", str(figure)]) == 0 and figure.stat().st_size > 0


def test_warm_start_curves_starts_anchored_selected_from_the_beyond_pick(bench, tmp_path, monkeypatch):
    """``--imitation anchored_selected``: each task's pick of the beyond selection, recorded under ``imitation``;
    not made twice where the pick is a BC already asked for; a task the records cannot select on is an error."""
    picks = {"hopper-medium": "bc_demos_own"}
    monkeypatch.setattr(warm_start_curves, "chosen_candidates", lambda records, config, source, n_demos: picks)
    out = tmp_path / "runs.jsonl"
    argv = ["--tasks", "hopper-medium", "--source", "tiny", "--suite-file", bench["suite"], "--seeds", "0",
            "--imitation", "bc_demos", "anchored_selected", "--imitation-updates", "20", "--critic-steps", "5",
            "--steps", "50", "--eval-every", "50", "--eval-episodes", "1", "--out", str(out)]  # fmt: skip
    assert warm_start_curves.main(argv) == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert [(r["variant"], r["imitation"]) for r in records] == [
        ("scratch", None), ("bc_demos", "bc_demos"), ("bc_demos+critic", "bc_demos"),
        ("anchored_selected", "bc_demos_own"), ("anchored_selected+critic", "bc_demos_own"),
    ]  # fmt: skip
    picks["hopper-medium"] = "bc_demos"  # the selection kept the BC that is run anyway
    other = tmp_path / "kept.jsonl"
    assert warm_start_curves.main([*argv[:-1], str(other)]) == 0
    assert [json.loads(line)["variant"] for line in other.read_text().splitlines()] == [
        "scratch", "bc_demos", "bc_demos+critic"
    ]  # fmt: skip
    picks.clear()
    with pytest.raises(SystemExit, match="selection-records"):
        warm_start_curves.main(argv)


def _selection_plan(
    bench, out: Path, selection_episodes: int, algorithm: str = "bc_demos", seeds: tuple[int, ...] = (0,)
) -> _bench_plan.Plan:
    """The smoke plan of ``algorithm`` with checkpoint selection at ``selection_episodes`` episodes."""
    import dataclasses

    config = _bench_config.load_config(extra_suites=[bench["suite"]])
    tasks = _bench_config.select_tasks(config, "tiny", ["hopper-*"])
    profile = dataclasses.replace(config.profiles["smoke"], selection_episodes=selection_episodes)
    return _bench_plan.make_plan(tasks, _bench_config.resolve_algorithms(config, [algorithm]), seeds, profile, out)


def test_checkpoint_selection_keeps_the_policy_nearest_d_star_and_changes_nothing_else(bench, first_run, tmp_path):
    (run,) = _selection_plan(bench, tmp_path / "straight", 2).runs
    (plain,) = _selection_plan(bench, tmp_path / "plain", 0).runs
    assert run.settings_hash == plain.settings_hash and run.profile.budget() == plain.profile.budget()
    record = _bench_worker.train_run(run)
    uninterrupted = next(r for r in _records(first_run) if r["algorithm"] == "bc_demos")
    assert record["evaluations"] == uninterrupted["evaluations"]  # the protocol's numbers are untouched
    assert record["final_score"] == uninterrupted["final_score"]
    distances = dict(record["selection_distance"])
    assert list(distances) == [update for update, _ in record["evaluations"]]
    assert distances != dict(record["state_distance"])  # episodes of their own, not the evaluation's
    chosen = record["checkpoint_selection"]
    assert chosen["update"] == min(distances, key=distances.get)
    assert chosen["selection_distance"] == min(distances.values())
    assert chosen["selection_episodes"] == 2 and record["selection_wall_s"] > 0
    last = record["evaluations"][-1][0]
    assert chosen["update"] < last, "these data keep an earlier policy: the rest of the test relies on it"
    assert chosen["score"] != chosen["last_policy_score"]  # the kept policy is scored, not the last one

    # stopped after the kept policy's evaluation and resumed: the checkpoint's kept policy is the one scored
    stop = next(i for i, (update, _) in enumerate(record["evaluations"], 1) if update == chosen["update"])
    (stopped,) = _selection_plan(bench, tmp_path / "stopped", 2).runs
    assert _bench_worker.train_run(stopped, max_evaluations=stop) is None
    assert _bench_worker.train_run(stopped)["checkpoint_selection"] == chosen

    # a selection over part of a run is another one: begun without it, or resumed with another number of
    # selection episodes (none included), the run's record has none
    for first, then in ((0, 2), (2, 3), (2, 0)):
        (begun,) = _selection_plan(bench, tmp_path / f"begun{first}{then}", first).runs
        assert _bench_worker.train_run(begun, max_evaluations=2) is None
        (resumed,) = _selection_plan(bench, tmp_path / f"begun{first}{then}", then).runs
        finished = _bench_worker.train_run(resumed)
        assert "checkpoint_selection" not in finished and "selection_wall_s" not in finished


def test_checkpoint_selection_changes_no_evaluation_of_seeds_trained_stacked(bench, tmp_path):
    with_it = _bench_worker.train_group(
        _bench_plan.RunGroup(tuple(_selection_plan(bench, tmp_path / "with", 2, "bc_all", (0, 2)).runs))
    )
    without = _bench_worker.train_group(
        _bench_plan.RunGroup(tuple(_selection_plan(bench, tmp_path / "without", 0, "bc_all", (0, 2)).runs))
    )
    assert [r["evaluations"] for r in with_it] == [r["evaluations"] for r in without]
    assert all("score" in r["checkpoint_selection"] for r in with_it)
    assert not any("checkpoint_selection" in r for r in without)


def test_a_negative_number_of_selection_episodes_is_refused(tmp_path):
    profiles = tmp_path / "profiles.yaml"
    profiles.write_text(
        "profiles:\n  p:\n    source: local\n    tasks: [t]\n    algorithms: [bc_all]\n    seeds: [0]\n"
        "    density_steps: 1\n    updates: 2\n    eval_every: 1\n    eval_episodes: 1\n    final_window: 1\n"
        "    batch_size: 2\n    learning_rate: 0.1\n    density_estimator: vae\n    density_learning_rate: 0.1\n"
        "    density_batch_size: 2\n    n_importance_samples: 1\n    log_interval: 1\n    selection_episodes: -1\n"
    )
    with pytest.raises(_bench_config.ConfigError, match="selection_episodes must be 0"):
        _bench_config._read_profiles(profiles)
