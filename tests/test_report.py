"""The report package (benchmarks/report/) on hand-made records: the statistics it publishes say what the records say.

These need no training: each record is a dict like the ones run_all.py writes, with only the fields the report
reads. The end-to-end report (figures, paper numbers, oracles) is tested in test_benchmarks.py.
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _bench_config  # noqa: E402
import _bench_plan  # noqa: E402
from report import figures, markdown, stats, tables  # noqa: E402
from report import records as rec  # noqa: E402

CONFIG = _bench_config.load_config()
BUDGET = CONFIG.profiles["standard"].budget()


def _record(task: str, algorithm: str, seed: int, final: float, *, budget=None, **extra) -> dict:
    record = {
        "profile": "standard",
        "source": "local",
        "task": task,
        "algorithm": algorithm,
        "seed": seed,
        "final_score": final,
        "max_score": final + 1.0,
        "budget": BUDGET if budget is None else budget,
        "evaluations": [[1, final], [2, final]],
        "wall_s": 1.0,
        "dataset": "local/hopper/medium-v0",
        "demonstrations": "local/hopper/expert-v0",
        "n_demos": 5,
        "reference": [0.0, 100.0],
    }
    record["key"] = _bench_plan.run_key("standard", "local", task, algorithm, seed)
    return {**record, **extra}


def _tasks(records: list[dict]) -> dict:
    (tasks,) = rec.group_records(records).values()
    return tasks


def test_aggregates_are_like_for_like_blocks_of_tasks_and_seeds():
    # t1 has 3 seeds of both algorithms, t2 only seed 0: a block of both tasks on seed 0, and a block of t1 alone
    # on all 3 seeds (the only one whose confidence intervals mean anything).
    records = [
        _record("t1", a, s, 10.0 * s + (a == "bc_all")) for a in ("adr_upper_bound", "bc_all") for s in (0, 1, 2)
    ]
    records += [_record("t2", a, 0, 5.0) for a in ("adr_upper_bound", "bc_all")]
    records.append(_record("t2", "adr_upper_bound", 1, 7.0))  # not shared by bc_all on t2: in no block
    tasks = _tasks(records)
    assert stats.aggregate_slices(tasks) == [(["t1", "t2"], [0]), (["t1"], [0, 1, 2])]
    matrices = stats.score_matrices(tasks, ["t1", "t2"], [0])
    np.testing.assert_array_equal(matrices["bc_all"], [[1.0, 5.0]])
    np.testing.assert_array_equal(stats.score_matrices(tasks, ["t1"], [0, 1, 2])["adr_upper_bound"], [[0], [10], [20]])


def test_the_deep_block_is_the_seed_set_with_the_most_runs():
    # t1 has seeds 0-3, t2 and t3 seeds 0-2, t4 seed 0: 3 tasks x 3 seeds (9 runs) beats t1 x 4 seeds (4 runs).
    seeds = {"t1": (0, 1, 2, 3), "t2": (0, 1, 2), "t3": (0, 1, 2), "t4": (0,)}
    records = [_record(t, a, s, 1.0) for t, ss in seeds.items() for s in ss for a in ("adr_upper_bound", "bc_all")]
    assert stats.aggregate_slices(_tasks(records)) == [
        (["t1", "t2", "t3", "t4"], [0]),
        (["t1", "t2", "t3"], [0, 1, 2]),
    ]


def test_an_algorithm_run_on_few_tasks_is_left_out_of_the_aggregates_and_named(tmp_path):
    records = [
        _record(t, a, s, 1.0) for t in ("t1", "t2", "t3") for s in (0, 1, 2) for a in ("adr_upper_bound", "bc_all")
    ]
    records.append(_record("t1", "bc_demos", 0, 9.0))  # a one-off run
    tasks = _tasks(records)
    assert stats.aggregate_algorithms(tasks) == (["adr_upper_bound", "bc_all"], ["bc_demos"])
    text = "\n".join(markdown._aggregate_section(CONFIG, tasks, tmp_path, "x", type("O", (), {"reps": 50})()))
    assert "Left out of the aggregates because they ran on too few of the tasks: `bc_demos`." in text
    assert "**3 task(s) x seeds 0, 1, 2**" in text and "| bc_demos |" not in text
    # A task still being run (some algorithms done) drops only that task, not the algorithms missing there.
    partial = records[:-1] + [_record("t4", "adr_upper_bound", 0, 1.0)]
    assert stats.aggregate_algorithms(_tasks(partial)) == (["adr_upper_bound", "bc_all"], [])


def test_tasks_of_two_domains_are_aggregated_apart(tmp_path):
    """Door's scores beside Gym-MuJoCo's: one aggregate set per domain (the paper's tables keep them apart), each
    over its own tasks; a report of one domain keeps its single heading and figure name."""
    records = [
        _record(task, a, s, 10.0 + s, domain=domain)
        for task, domain in (("door-human", "adroit"), ("hopper-medium", "gym_mujoco"), ("ant-medium", "gym_mujoco"))
        for a in ("adr_upper_bound", "bc_all")
        for s in (0, 1)
    ]
    options = type("O", (), {"reps": 50})()
    text = "\n".join(markdown._aggregate_section(CONFIG, _tasks(records), tmp_path, "x", options))
    gym, adroit = (
        text.index("### Aggregates over the Gym-MuJoCo tasks"),
        text.index("### Aggregates over the Adroit tasks"),
    )
    assert gym < adroit  # the paper's order, whatever the order of the records
    assert "**2 task(s) x seeds 0, 1** (hopper-medium, ant-medium)" in text
    assert "**1 task(s) x seeds 0, 1** (door-human)" in text
    assert (tmp_path / "aggregate_x__gym_mujoco.png").exists() and (tmp_path / "aggregate_x__adroit.png").exists()
    one_domain = [r for r in records if r["domain"] == "gym_mujoco"]
    text = "\n".join(markdown._aggregate_section(CONFIG, _tasks(one_domain), tmp_path, "y", options))
    assert "### Aggregates over tasks" in text and (tmp_path / "aggregate_y.png").exists()


def test_no_aggregate_block_without_a_seed_every_algorithm_shares():
    records = [_record("t1", "adr_upper_bound", 1, 1.0), _record("t1", "bc_all", 2, 2.0)]
    assert stats.aggregate_slices(_tasks(records)) == []


def test_aggregate_section_prints_no_interval_for_one_run_per_task_and_is_reproducible(tmp_path):
    records = [_record(t, a, 0, v) for t, v in (("t1", 1.0), ("t2", 3.0)) for a in ("adr_upper_bound", "bc_all")]
    records += [
        _record(t, a, s, 2.0 + s + (a == "bc_all"))
        for t in ("t1",)
        for a in ("bc_all", "adr_upper_bound")
        for s in (1, 2, 3)
    ]
    options = type("Options", (), {"reps": 200})()
    first = markdown._aggregate_section(CONFIG, _tasks(records), tmp_path, "x", options)
    text = "\n".join(first)
    one_run_block, full_block = text.split("**1 task(s) x seeds 0, 1, 2, 3**")
    assert "| adr_upper_bound | 2.0 n/a | 2.0 n/a | 1 |" in one_run_block
    assert "n/a" not in full_block
    ((low, high),) = re.findall(r"\| adr_upper_bound \| [\d.]+ \[([\d.]+), ([\d.]+)\]", full_block)
    assert float(low) < float(high)  # a real interval, not a zero-width one
    assert markdown._aggregate_section(CONFIG, _tasks(records), tmp_path, "x", options) == first  # same CIs
    assert (tmp_path / "aggregate_x.png").exists() and (tmp_path / "aggregate_x__block2.png").exists()


def test_rliable_intervals_are_seeded_per_entry_and_leave_the_global_stream_alone():
    engine = stats.interval_estimates
    scores = np.arange(12, dtype=float).reshape(4, 3)
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    _, alone = engine({"a": scores}, lambda x: np.array([x.mean()]), 100)
    _, together = engine({"b": scores[::-1] * 3, "a": scores}, lambda x: np.array([x.mean()]), 100)
    np.testing.assert_array_equal(alone["a"], together["a"])  # an entry's interval does not depend on the others
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_findings_compare_each_task_on_the_seeds_both_algorithms_have():
    # ADR has seeds 0-3 on t1 (mean 2.5) but beats bc_all on seed 0, the only seed bc_all has there.
    records = [_record("t1", "adr_upper_bound", s, [4.0, 0.0, 1.0, 5.0][s]) for s in range(4)]
    records += [_record("t1", "bc_all", 0, 3.0), _record("t1", "bc_demos", 0, 4.0), _record("t1", "bc_demos", 1, 9.0)]
    lines = markdown.findings(CONFIG, _tasks(records))
    (bc_all,) = [line for line in lines if "`bc_all (= adr_no_dwr)`" in line]
    assert "on 1 of 1 tasks" in bc_all and "wins on fewer seeds than the tables show: t1 (4.0 vs 3.0, seed 0)" in bc_all
    (demos,) = [line for line in lines if "`bc_demos`" in line]
    assert "on 0 of 1 tasks" in demos and "t1 (2.0 vs 6.5, seeds 0, 1)" in demos
    assert any("2 of 3 (task, algorithm) cells have fewer than 3 seeds" in line for line in lines)
    # Scores equal to one decimal get two, so that the sentence shows which is higher.
    close = [_record("t2", "adr_upper_bound", 0, 44.48), _record("t2", "bc_all", 0, 44.53)]
    (line,) = [line for line in markdown.findings(CONFIG, _tasks(close)) if "`bc_all (= adr_no_dwr)`" in line]
    assert "t2 (44.48 vs 44.53)" in line


def test_std_over_seeds_is_the_sample_std_and_short_cells_are_marked():
    assert tables.mean_std([1.0, 2.0]) == "1.5 ± 0.7"  # ddof=1: 0.707, not the population 0.5
    assert tables.mean_std([3.0]) == "3.0"
    records = [_record("t1", "adr_upper_bound", s, float(s)) for s in (0, 1)] + [_record("t1", "bc_all", 0, 4.0)]
    (row,) = [line for line in tables.overview_table(CONFIG, _tasks(records)) if line.startswith("| t1")]
    assert "| 0.5 ± 0.7 | 4.0 (n=1) |" in row


def test_records_of_an_earlier_budget_are_a_section_of_their_own_not_averaged_in():
    old = {**BUDGET, "updates": BUDGET["updates"] // 2}
    records = [_record("t1", "bc_all", 2, 3.0), _record("t1", "bc_all", 0, 1.0, budget=old)]  # the old one last
    groups = rec.group_records(records)
    assert len(groups) == 2 and all(len(tasks["t1"]["bc_all"]) == 1 for tasks in groups.values())
    summary = tables.summary_markdown(records, "standard", "local", CONFIG)
    assert "| t1 | bc_all (= adr_no_dwr) | 3.0 | 4.0 | 1 |" in summary  # the current budget's run only
    assert "| 1.0 |" not in summary
    only_old = tables.summary_markdown(records[1:], "standard", "local", CONFIG)
    assert "No finished runs of the current budget" in only_old and "1 runs of an earlier budget" in only_old


def test_sections_of_two_budgets_write_figures_of_their_own(tmp_path):
    old = {**BUDGET, "updates": BUDGET["updates"] // 2}
    records = [  # run_all.py never reruns a finished key, so the old budget's runs are other seeds
        _record("t1", a, seed, 1.0, budget=b)
        for a in ("adr_upper_bound", "bc_all")
        for seed, b in ((0, old), (2, BUDGET))
    ]
    options = type("Options", (), {"reps": 50, "tsne_points": 50, "command": "python benchmarks/report.py"})()
    text = markdown.results_markdown(records, CONFIG, tmp_path / "runs.jsonl", tmp_path / "docs", options)
    current, earlier = text.split("## Profile `standard`, source `local`")[1:]
    assert "earlier budget" in earlier and "earlier budget" not in current  # the current budget's section first
    figures = [set(re.findall(r"img/([\w.-]+\.png)", section)) for section in (current, earlier)]
    assert figures[0] and figures[1] and not figures[0] & figures[1]
    assert all((tmp_path / "docs" / "img" / name).exists() for name in figures[0] | figures[1])


def test_every_t_sne_panel_names_its_own_groups(tmp_path, monkeypatch):
    import matplotlib.figure

    rng = np.random.default_rng(0)
    groups = {
        "t1": {"expert (D*)": rng.normal(size=(20, 3)), "adr_upper_bound": rng.normal(size=(20, 3))},
        "t2": {name: rng.normal(size=(20, 3)) for name in ("expert (D*)", "adr_upper_bound", "bc_all")},
    }
    monkeypatch.setattr(figures, "_tsne_groups", lambda config, out, algorithms, n: groups[algorithms])
    legends = []
    monkeypatch.setattr(
        matplotlib.figure.Figure,
        "savefig",
        lambda fig, *a, **k: legends.extend([[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]),
    )
    assert figures.plot_action_tsne(CONFIG, tmp_path, {"t1": "t1", "t2": "t2"}, tmp_path / "tsne.png", 40)
    assert legends == [list(groups["t1"]), list(groups["t2"])]


def test_records_without_a_key_are_told_apart_by_seed_and_oracles_by_name():
    records = [{k: v for k, v in _record("t1", "bc_all", s, 1.0).items() if k != "key"} for s in (0, 2)]
    assert len(rec.latest_records(records)) == 2
    assert rec.is_oracle(CONFIG, "iql_oracle") and rec.is_oracle(CONFIG, "td3bc_oracle")
    assert not rec.is_oracle(CONFIG, "bc_all")


def test_the_report_says_which_configured_oracles_have_no_runs_and_why():
    with_iql = [_record("t1", "bc_all", 0, 1.0), _record("t1", "iql_oracle", 0, 1.0)]  # profile standard
    ran, cql = tables.oracle_notes(CONFIG, with_iql)
    assert ran.startswith("- `iql_oracle`: offline RL with the **true rewards**")
    assert cql.startswith("- `cql_oracle`") and "none of the algorithms of their profiles (`standard`)" in cql
    cql, iql = tables.oracle_notes(CONFIG, with_iql[:1])  # IQL is in the standard profile: planned, not run yet
    assert cql.startswith("- `cql_oracle`") and "--algorithms cql_oracle" in cql
    assert iql.startswith("- `iql_oracle`") and "planned by `standard` but with no runs yet" in iql
    assert "oracle-venv" in iql
    quick = tables.oracle_notes(CONFIG, [_record("t1", "bc_all", 0, 1.0, profile="quick")])
    assert len(quick) == 2 and all("none of the algorithms of their profiles (`quick`)" in n for n in quick)
    elsewhere = tables.oracle_notes(CONFIG, [_record("t1", "bc_all", 0, 1.0, profile="not-in-this-config")])
    assert all("of their profiles; run it with" in n for n in elsewhere)


@pytest.mark.parametrize("alias, target", [("adr_no_dwr", "bc_all")])
def test_display_names_come_from_same_as_in_the_config(alias, target):
    assert CONFIG.algorithms[alias].same_as == target
    assert rec.display_name(target, CONFIG) == f"{target} (= {alias})"
    assert rec.display_name("bc_demos", CONFIG) == "bc_demos"


def test_progress_counts_the_profiles_planned_runs_and_lists_what_is_missing():
    planned = rec.planned_runs(CONFIG, "standard", "local")
    # (Gym-MuJoCo + door-human / -cloned) x seeds {0, 2, 4, 6} x (7 imitation algorithms + IQL oracle)
    assert len(planned) == (12 + 2) * 4 * 8 == 448
    skipped = {("hopper-medium", "bc_demos", 6)} | {("ant-medium", a, s) for _, a, s in planned[:8] for s in (2, 4)}
    data = rec.planned_data(CONFIG, "standard", "local")
    ids = {task: {"dataset": d, "demonstrations": demos, "n_demos": n} for task, (d, demos, n) in data.items()}
    records = [_record(t, a, s, 1.0, **ids[t]) for t, a, s in planned if (t, a, s) not in skipped]
    lines = markdown._progress(CONFIG, "standard", "local", _tasks(records))
    assert (
        lines[0]
        == f"**Progress**: {448 - 17} of the 448 runs this profile plans on `local` are finished. Still to run:"
    )
    assert "- hopper-medium: seed 6 (bc_demos)" in lines
    assert "- ant-medium: seeds 2, 4 (every algorithm)" in lines
    assert markdown._progress(CONFIG, "standard", "no-such-source", _tasks(records)) == []
    # A run on datasets its task no longer names (remade since) is still to do.
    records[0] = {**records[0], "dataset": records[0]["dataset"].replace("-v0", "-v9")}
    lines = markdown._progress(CONFIG, "standard", "local", _tasks(records))
    assert lines[0].startswith(f"**Progress**: {448 - 18} of the 448") and "(1 runs in the tables" in lines[0]


def test_commits_are_listed_once_each_with_their_run_counts():
    records = [
        {"git_commit": "b" * 40, "git_changed_code": ["sb3_adr/adr.py"], "finished_at": "2026-12-14T01:00:00+0000"},
        {"git_commit": "a" * 40, "git_changed_code": [], "finished_at": "2026-12-13T01:00:00+0000"},
        {"git_commit": "b" * 40, "git_changed_code": [], "finished_at": "2026-12-14T02:00:00+0000"},
    ]
    assert tables.commit_summary(records) == f"{'a' * 12} (1), {'b' * 12} (2, 1 with uncommitted code changes)"


def test_old_records_whose_dirty_flag_counted_the_results_file_are_not_called_dirty():
    records = [
        {"git_commit": "a" * 40, "git_dirty": True, "finished_at": "2026-12-13T01:00:00+0000"},
        {"git_commit": "a" * 40, "git_dirty": True, "git_changed_code": [], "finished_at": "2026-12-13T02:00:00+0000"},
    ]
    summary = tables.commit_summary(records)
    assert summary.startswith(f"{'a' * 12} (2) (1 run predates the check")
    assert "uncommitted code changes" not in summary


def test_probabilities_of_improvement_compare_two_adr_algorithms_once():
    matrices = {
        name: np.full((2, 2), float(i)) for i, name in enumerate(["adr_upper_bound", "adr_density_ratio", "bc_all"])
    }
    pairs = [(x, y) for x, y, _ in stats.improvements(matrices, 20, CONFIG.adr_algorithms)]
    assert pairs == [
        ("adr_upper_bound", "adr_density_ratio"),
        ("adr_upper_bound", "bc_all"),
        ("adr_density_ratio", "bc_all"),
    ]


def test_the_algorithms_compared_as_adr_are_those_of_role_adr_in_the_config(tmp_path):
    # the three ADR objectives, in algorithms.yaml's order
    assert CONFIG.adr_algorithms == ("adr_upper_bound", "adr_weighted", "adr_density_ratio")
    tasks = {"t1": {a: [_record("t1", a, 0, score)] for a, score in [("adr_weighted", 5.0), ("bc_all", 4.0)]}}
    compared = "- `adr_weighted` has a higher mean final score"
    assert any(line.startswith(compared) for line in markdown.findings(CONFIG, tasks))
    shutil.copytree(_bench_config.CONFIG_DIR, tmp_path / "configs")
    algorithms = tmp_path / "configs" / "algorithms.yaml"
    text = algorithms.read_text()
    weighted = "adr_weighted:\n  label: ADR, weighted (Eq. 9)\n  role: adr"
    assert weighted in text
    algorithms.write_text(text.replace(weighted, weighted.replace("role: adr", "role: ablation")))
    config = _bench_config.load_config(tmp_path / "configs")
    assert config.adr_algorithms == ("adr_upper_bound", "adr_density_ratio")
    assert not any(line.startswith(compared) for line in markdown.findings(config, tasks))


def test_a_task_run_again_on_remade_datasets_shows_only_the_runs_on_the_new_data():
    """Seeds 0 and 2 on v0, then seed 0 again on v1 (same key: latest_records keeps it): seed 2's v0 run is left
    out of the tables and named in the note, not averaged with the v1 run."""
    v0 = {"dataset": "local/walker2d/medium-v0", "demonstrations": "local/walker2d/expert-v0"}
    v1 = {"dataset": "local/walker2d/medium-v1", "demonstrations": "local/walker2d/expert-v1"}
    old = [
        _record("walker2d-medium", "bc_all", seed, 10.0, finished_at=f"2026-12-14T0{seed}:00:00+0000", **v0)
        for seed in (0, 2)
    ]
    new = _record("walker2d-medium", "bc_all", 0, 50.0, finished_at="2026-12-16T10:00:00+0000", **v1)
    other_task = _record("hopper-medium", "bc_all", 0, 30.0, finished_at="2026-12-13T00:00:00+0000")
    kept, left_out = rec.split_by_data([*old, other_task, new])
    kept, left_out = rec.latest_records(kept), rec.latest_records(left_out)
    assert [(r["task"], r["seed"], r["final_score"]) for r in kept] == [
        ("hopper-medium", 0, 30.0),
        ("walker2d-medium", 0, 50.0),
    ]
    assert [(r["seed"], r["dataset"]) for r in left_out] == [(0, old[0]["dataset"]), (2, old[1]["dataset"])]
    (note,) = rec.left_out_note(left_out)
    assert (
        "2 runs on other data than their task's rows show (walker2d-medium: 2 on "
        "`local/walker2d/medium-v0` / `local/walker2d/expert-v0` (D* = 5 episodes)" in note
    )
    # An old-data record written after the new run of its key (a job started before the config moved on) is an
    # old run, left out: it must neither replace the new run (as deduplicating by key before the split would) nor
    # bring the old data back (the data the config names wins over the newest record's).
    assert rec.planned_data(CONFIG, "standard", "local")["walker2d-medium"] == (*v1.values(), 5)
    late_old = {**old[0], "finished_at": "2026-12-16T11:00:00+0000"}
    kept, left_out = rec.split_by_data([*old, other_task, new, late_old], CONFIG)
    assert [(r["task"], r["seed"], r["final_score"]) for r in rec.latest_records(kept)] == [
        ("hopper-medium", 0, 30.0),
        ("walker2d-medium", 0, 50.0),
    ]
    assert late_old in left_out
    # Of two records of one key on the same data, the one that finished last wins, whatever the file order.
    rerun = {**new, "final_score": 60.0, "finished_at": "2026-12-16T09:00:00+0000"}
    assert [r["final_score"] for r in rec.latest_records([new, rerun])] == [50.0]
    assert rec.left_out_note([]) == []
    # Records without ids (hand-written) are named too, not a crash.
    bare = {k: v for k, v in old[1].items() if k not in ("dataset", "demonstrations")}
    assert "on `None` / `None`" in rec.left_out_note([bare, old[0]])[0]


def test_tasks_are_shown_in_the_configs_order_not_in_the_order_their_runs_finished():
    records = [_record(task, "bc_all", 0, 1.0) for task in ("walker2d-medium", "hopper-medium", "not-in-config")]
    records.append(_record("hopper-medium-expert", "bc_all", 0, 1.0))
    ordered = markdown._in_config_order(CONFIG, "local", _tasks(records))
    assert list(ordered) == ["hopper-medium", "hopper-medium-expert", "walker2d-medium", "not-in-config"]


def test_tasks_whose_runs_are_on_superseded_data_stay_out_of_findings_and_aggregates():
    """walker2d-medium-expert on -v0 (lost and remade under a new version, which the config names now) is shown in
    the tables but must not move the aggregates and statements of the current benchmark."""
    data = rec.planned_data(CONFIG, "standard", "local")
    current = {"dataset": data["hopper-medium"][0], "demonstrations": data["hopper-medium"][1]}
    old = {"dataset": "local/walker2d/medium-expert-v0", "demonstrations": "local/walker2d/expert-v0"}
    assert data["walker2d-medium-expert"][0] != old["dataset"]
    records = [_record("hopper-medium", "bc_all", 0, 30.0, **current)]
    records += [_record("walker2d-medium-expert", "bc_all", 0, 50.0, **old)]
    kept, superseded = rec.split_superseded(CONFIG, "standard", "local", _tasks(records))
    assert list(kept) == ["hopper-medium"] and superseded == ["walker2d-medium-expert"]
    assert rec.split_superseded(CONFIG, "standard", "no-such-source", _tasks(records))[1] == []
    (note,) = markdown._superseded_note(superseded)
    assert "Not in these statements nor in the aggregates: walker2d-medium-expert" in note


def test_same_ids_with_other_fingerprints_are_other_data_but_a_missing_fingerprint_is_not():
    a = _record(
        "hopper-medium", "bc_all", 0, 1.0, finished_at="1", dataset_fingerprint="a", demonstrations_fingerprint="d"
    )
    b = _record(
        "hopper-medium", "bc_all", 2, 2.0, finished_at="2", dataset_fingerprint="b", demonstrations_fingerprint="d"
    )
    unknown = _record("hopper-medium", "bc_all", 4, 3.0, finished_at="0")
    assert rec.same_data(a, unknown) and rec.same_data(unknown, b) and not rec.same_data(a, b)
    kept, left_out = rec.split_by_data([a, b, unknown])
    assert [r["seed"] for r in kept] == [2, 4] and [r["seed"] for r in left_out] == [0]
    # The newest record without fingerprints would match both: the newest fingerprinted one decides.
    later = {**unknown, "finished_at": "2026-12-16T10:00:00+0000"}
    kept, left_out = rec.split_by_data([a, b, later])
    assert [r["seed"] for r in kept] == [2, 4] and [r["seed"] for r in left_out] == [0]
    # Another D* (n_demos edited) is other data; finished_at is compared as a time, not as text.
    assert not rec.same_data(a, {**a, "n_demos": 1})
    east = _record("hopper-medium", "bc_all", 0, 1.0, finished_at="2026-12-16T10:00:00+0100", dataset="x")
    west = _record("hopper-medium", "bc_all", 2, 1.0, finished_at="2026-12-16T09:30:00+0000", dataset="y")
    assert [r["dataset"] for r in rec.split_by_data([east, west])[0]] == ["y"]


def test_the_machines_and_libraries_of_the_runs_are_listed_with_counts():
    here = {"cpu_model": "Xeon", "cpus": 2}
    records = [
        _record("hopper-medium", "bc_all", 0, 1.0, machine=here, versions={"torch": "2.13.0", "mujoco": None}),
        _record("hopper-medium", "bc_all", 2, 1.0, machine=here, versions={"torch": "2.13.0", "mujoco": None}),
        _record("hopper-medium", "bc_all", 4, 1.0),
    ]
    assert tables.machine_summary(records) == (
        "Machines of the runs (runs each): Xeon, 2 CPUs (2); not recorded (1). Libraries: torch 2.13.0 (2)."
    )
    assert tables.machine_summary(records[2:]) == "The runs do not record their machine."
    no_versions = {k: v for k, v in records[0].items() if k != "versions"}
    assert tables.machine_summary([no_versions]) == "Machines of the runs (runs each): Xeon, 2 CPUs (1)."
    # The kernels numpy, its BLAS, torch and the C library chose are named where recorded: they explain last-bit
    # differences.
    amd = {
        "cpu_model": "AMD EPYC",
        "cpus": 2,
        "kernels": {"numpy_simd": "X86_V3", "blas": "openblas Haswell", "torch_cpu": "AVX2", "libm": "glibc 2.36, FMA"},
    }
    assert tables.machine_summary([_record("hopper-medium", "bc_all", 0, 1.0, machine=amd), no_versions]) == (
        "Machines of the runs (runs each): AMD EPYC, 2 CPUs, numpy X86_V3, BLAS openblas Haswell, torch AVX2, "
        "libm glibc 2.36, FMA (1); Xeon, 2 CPUs (1)."
    )


def test_the_papers_tables_put_its_other_methods_and_its_adr_beside_ours():
    records = [_record("hopper-medium", "adr_upper_bound", s, 40.0 + s) for s in (0, 2)]
    records += [_record("halfcheetah-medium-replay", a, 0, 3.0) for a in ("adr_upper_bound", "adr_weighted")]
    records[-1]["max_score"] = 12.5  # the weighted run: the paper's objective on this task
    records.append(_record("t1", "adr_upper_bound", 0, 1.0))  # in none of the paper's tables: no row
    text = "\n".join(tables.paper_tables(CONFIG, "local", _tasks(records)))
    header = "| task | ORIL (TD3+BC) | SQIL (TD3+BC) | IQ-Learn | ValueDICE | DemoDICE | SMODICE | CEIL | paper ADR |"
    assert header in text and "| t1 |" not in text and "IQL (OTR)" not in text  # no Adroit / Kitchen task run
    # the paper's row as printed, its ADR, ours under its protocol (max: final + 1) and ours (final)
    assert (
        "| hopper-medium | 42.1 | 45.2 | 17.2 | 59.8 | 50.2 | 54.1 | 94.5 | 69.0 ± 1.1 | 42.0 ± 1.4 | 41.0 ± 1.4 |"
        in text
    )
    assert (
        "| halfcheetah-medium-replay | 2.7 | 15.7 | 4.8 | 0.9 | 38.7 | 38.4 | 43.3 | 39.2 ± 0.1 | 12.5 | 3.0 |" in text
    )
    assert "`adr_weighted` on halfcheetah-medium-replay" in text
    kitchen = "\n".join(
        tables.paper_tables(CONFIG, "local", _tasks([_record("kitchen-mixed", "adr_upper_bound", 0, 9.0)]))
    )
    assert (
        "Kostrikov" in kitchen
        and "| kitchen-mixed | 51.5 | 51.0 | 51.0 | 50.0 | - | 87.5 ± 1.8 | 10.0 | 9.0 |" in kitchen
    )
    assert tables.paper_tables(CONFIG, "local", _tasks([_record("t1", "adr_upper_bound", 0, 1.0)])) == []


# The totals the paper prints under each column of its two result tables (tasks summed, totals), to check
# published.yaml's transcription of the rows; its Kitchen total of BC is printed 104.5 but its rows sum to 154.5
# (as its Kitchen & Adroit total, 259, says).
PAPER_TOTALS = {
    "gym_mujoco": [(("hopper", "halfcheetah", "walker2d", "ant"), [408.8, 192, 169.2, 316.9, 751.2, 724.7, 912.5])],
    "adroit_kitchen": [
        (("door", "hammer", "pen", "relocate"), [104.5, 93.6, 118.1, 122.2, 153.3]),
        (("kitchen",), [154.5, 144.6, 159.8, 150.0]),  # IQL (CLUE): no Kitchen numbers
    ],
}


@pytest.mark.parametrize("table", sorted(PAPER_TOTALS))
def test_the_papers_other_methods_are_transcribed_to_its_printed_totals(table):
    rows = CONFIG.published["other_methods"][table]["rows"]
    for domains, totals in PAPER_TOTALS[table]:
        chosen = [values for task, values in rows.items() if task.split("-")[0] in domains]
        sums = [sum(values[column] for values in chosen) for column in range(len(totals))]
        np.testing.assert_allclose(sums, totals, atol=0.11)  # the paper rounds its totals to one decimal


def test_an_other_methods_row_of_the_wrong_length_is_a_config_error_naming_it(tmp_path):
    config_dir = tmp_path / "configs"
    shutil.copytree(_bench_config.CONFIG_DIR, config_dir)
    path = config_dir / "published.yaml"
    path.write_text(path.read_text().replace("door-cloned: [0.0, 0.4, 1.6, 0.01, 0.02]", "door-cloned: [0.0, 0.4]"))
    with pytest.raises(_bench_config.ConfigError, match=r"other_methods\.adroit_kitchen\.rows\.door-cloned.*5"):
        _bench_config.load_config(config_dir)


def test_runs_on_another_d_star_size_get_rows_of_their_own():
    """A profile's ``n_demos: [5, 1]``: the runs with 1 demonstration (keys ``...__d1``) are not other data hiding
    the 5-demonstration runs of the same task, but a task of their own."""
    five = [_record("t1", "bc_all", s, 1.0) for s in (0, 2)]
    one = [{**r, "n_demos": 1, "key": r["key"] + "__d1", "final_score": 9.0} for r in five]
    kept, left_out = rec.split_by_data(rec.label_tasks(five + one), CONFIG)
    assert not left_out
    tasks = _tasks(kept)
    assert list(tasks) == ["t1", "t1__d1"] and [r["final_score"] for r in tasks["t1__d1"]["bc_all"]] == [9.0, 9.0]
    assert rec.label_tasks(five) == five  # records of the default size keep their task


def test_the_ood_heatmap_draws_every_task_and_its_titles_clear_the_row_above(tmp_path):
    """Two tasks of three algorithms: a row each, and a row's two-line titles do not sit on the x labels of the row
    above (they did before the figure used constrained layout)."""
    rng = np.random.default_rng(0)
    records = []
    for task, dims in (("hopper-medium", 3), ("walker2d-medium", 6)):
        expert = rng.uniform(-1, 1, (20, dims))
        for algorithm in ("adr_upper_bound", "bc_demos", "iql_oracle"):
            name = f"actions/{task}__{algorithm}.npz"
            (tmp_path / "actions").mkdir(exist_ok=True)
            policy = np.clip(expert + rng.normal(0, 0.3, expert.shape), -1, 1)
            np.savez(tmp_path / name, tail_expert_actions=expert, tail_policy_actions=policy)
            records.append(_record(task, algorithm, 0, 50.0, actions_file=name))
    fig = figures.ood_heatmap_figure(CONFIG, tmp_path, _tasks(records))
    axes = np.array(fig.axes[: 2 * 4]).reshape(2, 4)  # the colour bars come after the panels
    assert [ax.get_title().splitlines()[0] for ax in axes[:, 0]] == ["hopper-medium", "walker2d-medium"]
    assert [len(ax.get_images()[0].get_array()) for ax in axes[:, 1]] == [3, 6]  # action dimensions as rows
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    for upper, lower in zip(axes[0], axes[1]):
        label = upper.xaxis.label.get_window_extent(renderer)
        title = lower.title.get_window_extent(renderer)
        assert title.y1 < label.y0  # display coordinates grow upwards
    assert figures.ood_heatmap_figure(CONFIG, tmp_path / "none", _tasks(records)) is None
    figures._plt().close(fig)
