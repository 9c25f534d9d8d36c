"""The "beyond the paper" section: the reward-free selections read state distances only, and the section compares
every method with the selected BC on D* and with BC on D, per demonstration setting."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from report import beyond  # noqa: E402

DISTANCES = {  # per algorithm: the final state distance of each seed
    "bc_all": [3.0, 3.0],
    "bc_demos": [1.0, 1.2],
    "bc_demos_own": [0.5, 0.7],  # closer: the selected BC on D*
    "anchored_t05": [0.9, 0.9],
    "anchored_t1": [0.4, 0.5],  # closest of all: the selected anchored setting
    "anchored_t2": [0.6, 0.6],
    "anchored_t4": [0.7, 0.7],
    "anchored_t8": [0.8, 0.8],
    "anchored_own_t4": [0.75, 0.75],
    "anchored_own_t8": [0.85, 0.85],
}


def record(algorithm: str, seed: int, score: float, distance: float, n_demos: int = 5) -> dict:
    return {
        "algorithm": algorithm,
        "seed": seed,
        "n_demos": n_demos,
        "final_score": score,
        "final_window": 2,
        "state_distance": [[1, 99.0], [2, distance], [3, distance]],  # only the final window counts
        "weight_statistics": {"weight_mean_on_dataset": 2.0, "weight_mean_on_demonstrations": -1.0,
                              "demonstrations_share": 0.8},
    }  # fmt: skip


def tasks_with(scores: dict[str, list[float]], n_demos: int = 5) -> dict:
    return {
        "hopper-medium": {
            name: [record(name, seed, scores[name][i], d, n_demos) for i, (seed, d) in enumerate(zip((0, 2), ds))]
            for name, ds in DISTANCES.items()
        }
    }


SCORES = {name: [10.0 * i, 10.0 * i + 1] for i, name in enumerate(DISTANCES)}


def test_the_selections_follow_the_state_distances():
    _, chosen = beyond.with_selections(tasks_with(SCORES))
    assert chosen == {"hopper-medium": {"bc_demos_selected": "bc_demos_own", "anchored_selected": "anchored_t1"}}


def test_the_selections_never_read_a_return():
    reversed_scores = {name: [-v for v in values] for name, values in SCORES.items()}  # the order of returns flipped
    _, chosen = beyond.with_selections(tasks_with(reversed_scores))
    assert chosen["hopper-medium"]["anchored_selected"] == "anchored_t1"
    stripped = tasks_with(SCORES)
    for runs in stripped["hopper-medium"].values():
        for run in runs:
            del run["final_score"]  # the selection runs without any score in the records
    _, chosen_without_scores = beyond.with_selections(stripped)
    assert chosen_without_scores == {
        "hopper-medium": {"bc_demos_selected": "bc_demos_own", "anchored_selected": "anchored_t1"}
    }


def test_the_anchored_selection_can_pick_the_setting_anchored_on_bc_with_its_own_statistics():
    tasks = tasks_with(SCORES)
    for run in tasks["hopper-medium"]["anchored_own_t4"]:
        run["state_distance"] = [[1, 0.1], [2, 0.1]]  # the closest of every candidate
    _, chosen = beyond.with_selections(tasks)
    assert chosen["hopper-medium"]["anchored_selected"] == "anchored_own_t4"


def test_a_tie_keeps_bc_on_demonstrations():
    tasks = tasks_with(SCORES)
    for name in beyond.ANCHORED_CANDIDATES:
        for run in tasks["hopper-medium"][name]:
            run["state_distance"] = [[1, 0.6], [2, 0.6]]  # as close as the selected BC (0.5, 0.7: mean 0.6)
    _, chosen = beyond.with_selections(tasks)
    assert chosen["hopper-medium"]["anchored_selected"] == "bc_demos_own"


def test_the_section_reports_each_setting_against_both_baselines():
    tasks = tasks_with(SCORES)
    for name, runs in tasks_with(SCORES, n_demos=1)["hopper-medium"].items():
        tasks["hopper-medium"][name] += runs
    text = "\n".join(beyond.beyond_section(tasks, reps=50))
    assert "### LfD(1)" in text and "### LfD(5)" in text
    assert "P(> bc_demos_selected)" in text and "P(> bc_all)" in text
    row = next(line for line in text.splitlines() if line.startswith("| anchored_selected |"))
    # anchored_t1 (the selection) beats bc_demos_own on both seeds: probability of improvement 1
    assert row.split("|")[3].strip().startswith("1.00")
    assert "| hopper-medium | anchored_t1 | 2 | -1 | 0.8 |" in text  # the weight table names the chosen setting


def test_the_targets_are_the_beyond_benchmarks_only():
    with_targets = "\n".join(beyond.beyond_section(tasks_with(SCORES), reps=50))
    without = "\n".join(beyond.beyond_section(tasks_with(SCORES), reps=50, targets=False))
    assert "The issue's targets" in with_targets and "The issue's targets" not in without
    assert "| anchored_selected |" in without  # the rest of the section stays


def test_a_figure_over_rows_shows_the_selected_methods_in_place_of_their_candidates():
    tasks = tasks_with(SCORES)
    tasks["hopper-medium__w0.3"] = tasks_with(SCORES)["hopper-medium"]
    tasks["hopper-medium__w0.3"]["anchored_t1"] = [  # under noise anchored_t1 is far: BC on D* (own) is kept
        record("anchored_t1", seed, score, 5.0) for seed, score in ((0, 40.0), (2, 41.0))
    ]
    shown = beyond.selected_in_place_of_candidates(tasks)
    names = {"bc_all", "bc_demos", "bc_demos_selected", "anchored_selected"}
    assert {row: set(algorithms) for row, algorithms in shown.items()} == dict.fromkeys(tasks, names)
    assert shown["hopper-medium"]["anchored_selected"] == tasks["hopper-medium"]["anchored_t1"]
    assert shown["hopper-medium__w0.3"]["anchored_selected"] == tasks["hopper-medium__w0.3"]["bc_demos_own"]


def test_the_weight_table_prints_no_w_where_the_selection_kept_bc_on_demonstrations():
    tasks = tasks_with(SCORES)
    for run in tasks["hopper-medium"]["bc_demos_own"]:
        run["weight_statistics"] = {"demonstrations_share": 1.0}  # what a BC-on-D* run records: no W
    for name in beyond.ANCHORED_CANDIDATES:
        for run in tasks["hopper-medium"][name]:
            run["state_distance"] = [[1, 0.9], [2, 0.9]]  # every anchored setting farther than BC on D*
    text = "\n".join(beyond.beyond_section(tasks, reps=50))
    assert "| hopper-medium | bc_demos_own | - | - | 1 |" in text and "nan" not in text


@pytest.mark.parametrize("missing", ["bc_demos_own", "anchored_t2"])
def test_a_task_without_every_candidate_gets_no_selection(missing):
    tasks = tasks_with(SCORES)
    del tasks["hopper-medium"][missing]
    selected, chosen = beyond.with_selections(tasks)
    assert beyond.SELECTED_ANCHORED not in selected["hopper-medium"]


def test_the_per_task_check_names_a_task_below_bc_by_more_than_its_spread():
    tasks = tasks_with(SCORES)
    for run, score in zip(tasks["hopper-medium"]["anchored_t1"], (0.0, 1.0)):  # far below bc_demos_own (20, 21)
        run["final_score"] = score
    selected, chosen = beyond.with_selections(tasks)
    row = next(line for line in beyond.per_task_check(selected, chosen) if line.startswith("| hopper-medium |"))
    assert row.endswith("| **below** |") and "-20.0" in row
    for run, score in zip(tasks["hopper-medium"]["anchored_t1"], (20.0, 20.1)):  # 0.45 below, spread 0.71
        run["final_score"] = score
    selected, chosen = beyond.with_selections(tasks)
    assert beyond.per_task_check(selected, chosen)[-1].endswith("| within the spread |")


def test_the_per_task_check_calls_a_kept_bc_a_tie_not_within_the_spread():
    tasks = tasks_with(SCORES)
    for name in beyond.ANCHORED_CANDIDATES:
        for run in tasks["hopper-medium"][name]:
            run["state_distance"] = [[1, 9.0], [2, 9.0]]  # every anchored setting farther than BC: BC is kept
    selected, chosen = beyond.with_selections(tasks)
    assert chosen["hopper-medium"]["anchored_selected"] == "bc_demos_own"
    assert beyond.per_task_check(selected, chosen)[-1].endswith("| +0.0 | 0.7 | tie (BC on D* kept) |")


def test_the_targets_table_says_which_of_the_issues_targets_are_met_so_far():
    tasks = {"hopper-medium-expert": tasks_with(SCORES)["hopper-medium"]}
    text = "\n".join(beyond.beyond_section(tasks, reps=50))
    targets = text.split("The issue's targets for anchored_selected, LfD(5), over the 1 tasks so far:")[1]
    rows = [line for line in targets.splitlines() if line.startswith("| ")][1:5]
    assert rows[0].startswith("| P(anchored_selected > bc_demos_selected) >= 0.6 | 1.00") and rows[0].endswith(" yes |")
    assert rows[1].startswith("| P(anchored_selected > bc_all) >= 0.9 | 1.00") and rows[1].endswith(" yes |")
    assert rows[2].endswith("| none below | yes |")
    assert rows[3].endswith("| hopper-medium-expert: above | yes |")
    for run, score in zip(tasks["hopper-medium-expert"]["anchored_t1"], (0.0, 1.0)):  # the selection, far below BC
        run["final_score"] = score
    text = "\n".join(beyond.beyond_section(tasks, reps=50))
    rows = [line for line in text.split("so far:")[1].splitlines() if line.startswith("| ")][1:5]
    assert rows[0].endswith(" **no** |") and rows[2].endswith("| hopper-medium-expert below | **no** |")
    assert rows[3].endswith("| hopper-medium-expert: **below** | **no** |")
    one = tasks_with(SCORES, n_demos=1)
    text = "\n".join(beyond.beyond_section(one, reps=50))
    rows = [line for line in text.split("LfD(1), over the 1 tasks so far:")[1].splitlines() if line.startswith("| ")]
    assert [row.split(" | ")[0] for row in rows[1:3]] == [
        "| P(anchored_selected > bc_demos_selected) >= 0.75",
        "| P(anchored_selected > bc_all) >= 0.75",
    ]


def test_the_curve_change_is_zero_on_a_flat_curve_and_shows_a_rising_one():
    flat = {"final_window": 2, "evaluations": [[i, 5.0] for i in range(1, 11)]}
    rising = {"final_window": 2, "evaluations": [[i, float(i)] for i in range(1, 11)]}
    assert beyond.curve_change(flat) == 0.0
    assert beyond.curve_change(rising) == (9.5 - 4.5)
    assert np.isnan(beyond.curve_change({"final_window": 3, "evaluations": [[1, 1.0], [2, 2.0]]}))
    table = "\n".join(beyond.curve_changes({"t": {"bc_all": [rising], "dwbc": [flat]}}))
    assert "| bc_all | +5.0 | +5.0 | 1 |" in table and "| dwbc | +0.0 | +0.0 | 1 |" in table


def test_a_method_still_on_fewer_seeds_is_left_out_of_the_aggregates_not_the_seeds():
    tasks = tasks_with(SCORES)
    tasks["hopper-medium"]["dwbc"] = [record("dwbc", 0, 50.0, 0.3)]  # one of the two seeds done
    text = "\n".join(beyond.beyond_section(tasks, reps=50))
    assert "Aggregates over 1 tasks x 2 seeds" in text
    assert "Not in the aggregates yet (on fewer seeds than the others): dwbc." in text
    assert not any(line.startswith("| dwbc |") for line in text.splitlines())
    assert beyond.on_every_seed(tasks, ["bc_all", "dwbc"]) == (["bc_all"], ["dwbc"])


def _beyond_records(config, distances: dict[str, list[float]], n_demos: int, budget: dict) -> list[dict]:
    """``record``s as run_all.py writes them for the local hopper-medium task of the ``beyond`` profile."""
    from report.records import planned_data

    suffix = "" if n_demos == 5 else f"__d{n_demos}"
    dataset, demonstrations, _ = planned_data(config, "beyond", "local")["hopper-medium" + suffix]
    return [
        {**record(name, seed, 1.0, distance, n_demos), "profile": "beyond", "source": "local", "task": "hopper-medium",
         "budget": budget, "key": f"beyond__local__hopper-medium__{name}__s{seed}{suffix}", "dataset": dataset,
         "demonstrations": demonstrations}
        for name, ds in distances.items() for seed, distance in zip((0, 2), ds)
    ]  # fmt: skip


def test_the_chosen_candidates_are_the_current_budgets_picks_per_setting():
    """What warm_start_curves.py trains as ``anchored_selected``: the pick of each setting's runs on the beyond
    profile's budget; runs of another budget and a task without every candidate give none."""
    from _bench_config import load_config

    config = load_config()
    budget = config.profiles["beyond"].budget()
    closer_t2 = {**DISTANCES, "anchored_t2": [0.1, 0.1]}
    records = _beyond_records(config, DISTANCES, 5, budget) + _beyond_records(config, closer_t2, 1, budget)
    assert beyond.chosen_candidates(records, config, "local", 5) == {"hopper-medium": "anchored_t1"}
    assert beyond.chosen_candidates(records, config, "local", 1) == {"hopper-medium__d1": "anchored_t2"}
    incomplete = [r for r in records if r["algorithm"] != "anchored_t8"]
    assert beyond.chosen_candidates(incomplete, config, "local", 5) == {}
    stale = _beyond_records(config, DISTANCES, 5, {**budget, "updates": 7})  # made at another budget
    assert beyond.chosen_candidates(stale, config, "local", 5) == {}


def test_the_criterion_check_measures_how_the_distance_orders_scores_across_and_along_runs():
    closer_scores_higher = {"evaluations": [[1, 10.0], [2, 30.0], [3, 20.0]],
                            "state_distance": [[1, 0.9], [2, 0.1], [3, 0.5]]}  # fmt: skip
    assert beyond.within_run_agreement(closer_scores_higher) == pytest.approx(1.0)
    farther_scores_higher = dict(closer_scores_higher, evaluations=[[1, 30.0], [2, 10.0], [3, 20.0]])
    assert beyond.within_run_agreement(farther_scores_higher) == pytest.approx(-1.0)
    assert np.isnan(beyond.within_run_agreement({"evaluations": [[1, 1.0]], "state_distance": []}))

    # final scores that fall as the final distance grows, in CRITERION_RUNS; a method outside it is ignored
    scores = {name: [-10 * d for d in ds] for name, ds in DISTANCES.items()}
    tasks = tasks_with(scores)
    for runs in tasks["hopper-medium"].values():
        for run in runs:  # the first evaluation is the farthest (99.0) and the lowest
            run["evaluations"] = [[1, -1e6], [2, run["final_score"]], [3, run["final_score"]]]
    tasks["hopper-medium"]["dwbc"] = [record("dwbc", 0, -1000.0, 0.0)]  # would break the order if counted
    (row,) = beyond.criterion_check(tasks)[2:]
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[:3] == ["hopper-medium", "1.00", str(2 * len(beyond.CRITERION_RUNS))]
    assert cells[3:] == ["1.00", str(2 * (len(beyond.BC_CANDIDATES) + len(beyond.ANCHORED_CANDIDATES)))]


def test_the_checkpoint_check_sets_the_kept_policys_score_beside_the_final_one():
    tasks = tasks_with(SCORES)
    assert beyond.checkpoint_check(*beyond.with_selections(tasks), reps=50) == []  # runs made without it
    for runs in tasks["hopper-medium"].values():
        for run in runs:  # the kept policy scores 5 more than the final evaluations, kept at update 2
            run["checkpoint_selection"] = {"update": 2, "selection_distance": 0.1, "score": run["final_score"] + 5,
                                           "last_policy_score": run["final_score"]}  # fmt: skip
    lines = beyond.checkpoint_check(*beyond.with_selections(tasks), reps=50)
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines if line.startswith("| hopper-medium")]
    # the selected BC is bc_demos_own (scores 20, 21), the selected anchored setting anchored_t1 (40, 41)
    assert rows == [
        ["hopper-medium", "bc_demos_selected (bc_demos_own)", "20.5 ± 0.7", "25.5 ± 0.7", "+5.0", "20.5 ± 0.7", "2"],
        ["hopper-medium", "anchored_selected (anchored_t1)", "40.5 ± 0.7", "45.5 ± 0.7", "+5.0", "40.5 ± 0.7", "2"],
    ]
    probabilities = {line.split(" | ", 1)[1]: line.split(" | ")[0] for line in lines if line.startswith("| 1.00")}
    assert "anchored_selected, checkpoint selected | anchored_selected |" in probabilities
    assert "bc_demos_selected, checkpoint selected | bc_demos_selected |" in probabilities

    del tasks["hopper-medium"]["anchored_t1"][0]["checkpoint_selection"]["score"]  # one over part of its run
    assert beyond.checkpoint_check(*beyond.with_selections(tasks), reps=50) == []
    del tasks["hopper-medium"]["anchored_t1"][0]["checkpoint_selection"]  # one made without it: no row either
    assert beyond.checkpoint_check(*beyond.with_selections(tasks), reps=50) == []
