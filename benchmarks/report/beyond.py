"""The "beyond the paper" comparison: reward-free selections, and every method against the stronger BC on D* and
against BC on D, per demonstration setting (LfD(5): the tasks as listed; LfD(1): their ``__d1`` rows).

Two choices are made from the runs' state distances (``sb3_adr.selection``: how far the states a policy visits
at its final evaluations are from D*'s), never from a return:

- ``bc_demos_selected``: per task, BC on D* with D's or with D*'s own observation statistics;
- ``anchored_selected``: per task, the selected BC on D* or one of the anchored settings (five temperatures with
  D's observation statistics, two with D*'s own; the BC first, so a tie keeps it).

Each selected method is reported on every seed of the chosen setting, as a user who chose the setting by the
criterion would get it.

Runs made with checkpoint selection (the profile's ``selection_episodes``) also carry the score of the policy each
kept at its smallest state distance on episodes of its own; :func:`checkpoint_check` sets it beside the final
score of the two selected methods, on the tasks that have it (a held-out test: it joined during the fifth task,
halfcheetah-medium, before its runs with one demonstration).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from _bench_config import Config

from sb3_adr.selection import select_per_task
from sb3_adr.weight_export import spearman

from .records import Records, current_budget_id, group_records, label_tasks, split_by_data, split_superseded
from .stats import aggregates, interval_estimates, score_matrices, shared_seeds
from .tables import mean_std

BC_CANDIDATES = ("bc_demos", "bc_demos_own")  # simplest first
ANCHORED_WITH_D_STATISTICS = ("anchored_t05", "anchored_t1", "anchored_t2", "anchored_t4", "anchored_t8")
ANCHORED_CANDIDATES = (
    *ANCHORED_WITH_D_STATISTICS,
    "anchored_own_t4",  # D*'s own observation statistics: anchored on bc_demos_own rather than bc_demos
    "anchored_own_t8",
)
SELECTED_BC, SELECTED_ANCHORED = "bc_demos_selected", "anchored_selected"
WEIGHT_KEYS = ("weight_mean_on_dataset", "weight_mean_on_demonstrations", "demonstrations_share")
BASELINES = (SELECTED_BC, "bc_all")
TRAINED_ON_D = ("bc_all", "adr_density_ratio", *ANCHORED_CANDIDATES, "iswbc", "dwbc")
# The runs the criterion check orders across: BC on D, both BCs on D* and the anchored objective at the five
# temperatures with D's statistics (every task has had them from the start; the two with D*'s own joined later).
CRITERION_RUNS = ("bc_all", *BC_CANDIDATES, *ANCHORED_WITH_D_STATISTICS)
# a selected method's runs scored at the policy their checkpoint selection kept (a format string: the method)
CHECKPOINT_SELECTED_LABEL = "{}, checkpoint selected"


def final_distance(record: dict) -> float:
    """The mean state distance over the evaluations behind the final score (NaN without distances)."""
    distances = [distance for _, distance in record.get("state_distance", [])]
    window = int(record.get("final_window", 1))
    return float(np.mean(distances[-window:])) if distances else float("nan")


def _distances(tasks: dict[str, dict[str, Records]], candidates: Sequence[str]) -> dict[str, dict[str, list]]:
    return {
        task: {name: [final_distance(r) for r in algorithms[name]] for name in candidates if name in algorithms}
        for task, algorithms in tasks.items()
        if all(name in algorithms for name in candidates)
    }


def with_selections(tasks: dict[str, dict[str, Records]]) -> tuple[dict[str, dict[str, Records]], dict[str, dict]]:
    """``tasks`` with the two selected methods added (their records are the chosen candidate's, relabelled), and
    ``{task: {selected method: chosen candidate}}``. Reads the state distances only."""
    tasks = {task: dict(algorithms) for task, algorithms in tasks.items()}
    chosen: dict[str, dict[str, str]] = {task: {} for task in tasks}
    for task, name in select_per_task(_distances(tasks, BC_CANDIDATES)).items():
        tasks[task][SELECTED_BC] = tasks[task][name]
        chosen[task][SELECTED_BC] = name
    anchored_pool = {
        task: {SELECTED_BC: candidates.pop(SELECTED_BC), **candidates}
        for task, candidates in _distances(tasks, (SELECTED_BC, *ANCHORED_CANDIDATES)).items()
    }
    for task, name in select_per_task(anchored_pool).items():
        tasks[task][SELECTED_ANCHORED] = tasks[task][name]
        chosen[task][SELECTED_ANCHORED] = chosen[task][SELECTED_BC] if name == SELECTED_BC else name
    return tasks, chosen


def chosen_candidates(records: Records, config: Config, source: str, n_demos: int) -> dict[str, str]:
    """``{task: the candidate anchored_selected stands for}`` over the ``beyond`` runs in ``records`` of the
    profile's current budget and data with ``n_demos`` demonstrations: what a user who chose by the reward-free
    criterion would train (``benchmarks/tools/warm_start_curves.py`` starts online RL from it). A task without
    every candidate yet has no entry."""
    records = split_by_data(label_tasks(records), config)[0]
    group = group_records(records).get(("beyond", source, current_budget_id(config, "beyond")), {})
    tasks = settings(split_superseded(config, "beyond", source, group)[0]).get(f"LfD({n_demos})", {})
    return {
        task: picks[SELECTED_ANCHORED]
        for task, picks in with_selections(tasks)[1].items()
        if SELECTED_ANCHORED in picks
    }


def selected_in_place_of_candidates(tasks: dict[str, dict[str, Records]]) -> dict[str, dict[str, Records]]:
    """``tasks`` with the two selected methods in place of the candidates they choose from, per row and setting
    (``bc_demos``, the paper's BC on D*, stays): the methods a user can run, as a figure over rows shows them."""
    candidates = {*BC_CANDIDATES, *ANCHORED_CANDIDATES} - {"bc_demos"}
    merged: dict[str, dict[str, Records]] = {}
    for setting_tasks in settings(tasks).values():
        for task, algorithms in with_selections(setting_tasks)[0].items():
            merged[task] = {name: runs for name, runs in algorithms.items() if name not in candidates}
    return merged


def settings(tasks: dict[str, dict[str, Records]]) -> dict[str, dict[str, dict[str, Records]]]:
    """``{"LfD(n)": tasks of that D* size}``, from the runs' ``n_demos``."""
    split: dict[str, dict[str, dict[str, Records]]] = {}
    for task, algorithms in tasks.items():
        sizes = {r.get("n_demos") for runs in algorithms.values() for r in runs}
        for size in sorted(size for size in sizes if size is not None):
            runs = {name: [r for r in records if r.get("n_demos") == size] for name, records in algorithms.items()}
            split.setdefault(f"LfD({size})", {})[task] = {name: r for name, r in runs.items() if r}
    return split


def pair_probabilities(
    matrices: dict[str, np.ndarray], pairs: Sequence[tuple[str, str]], reps: int
) -> dict[tuple[str, str], tuple[float, float, float]]:
    """P(X > Y) for each pair ``(X, Y)`` of ``matrices``' methods (rliable, stratified bootstrap): the point
    estimate and the 95% CI's bounds, keyed by the pair."""
    from rliable import metrics

    if not pairs:
        return {}
    keyed = {f"{x} | {y}": (x, y) for x, y in pairs}
    points, intervals = interval_estimates(
        {key: (matrices[x], matrices[y]) for key, (x, y) in keyed.items()}, metrics.probability_of_improvement, reps
    )
    return {
        pair: (float(np.ravel(points[key])[0]), *(float(np.ravel(v)[0]) for v in intervals[key]))
        for key, pair in keyed.items()
    }


def _probabilities(matrices: dict[str, np.ndarray], reps: int) -> dict[tuple[str, str], tuple]:
    """P(improvement) of every method over each baseline of :data:`BASELINES` that ``matrices`` holds."""
    pairs = [(x, y) for y in BASELINES if y in matrices for x in matrices if x != y]
    return pair_probabilities(matrices, pairs, reps)


def beyond_section(tasks: dict[str, dict[str, Records]], reps: int, targets: bool = True) -> list[str]:
    """The section's Markdown: per setting, a table of final scores with the selections, the aggregates and the
    probabilities of improvement over the selected BC on D* and over BC on D, and the anchored runs' weights;
    with ``targets``, the issue's targets (they are the ``beyond`` benchmark's, not another profile's)."""
    lines = ["## Beyond the paper: against the stronger BC on D*", ""]
    for setting, setting_tasks in settings(tasks).items():
        setting_tasks, chosen = with_selections(setting_tasks)
        names = sorted({name for algorithms in setting_tasks.values() for name in algorithms})
        lines += [f"### {setting}", "", "| task | " + " | ".join(names) + " | selected |"]
        lines.append("|---" * (len(names) + 2) + "|")
        for task, algorithms in sorted(setting_tasks.items()):
            cells = [mean_std([r["final_score"] for r in algorithms[n]]) if n in algorithms else "" for n in names]
            picks = ", ".join(f"{k}: {v}" for k, v in chosen[task].items())
            lines.append(f"| {task} | " + " | ".join(cells) + f" | {picks} |")
        full, partial = on_every_seed(setting_tasks, names)
        aggregated = {
            t: {n: runs for n, runs in algorithms.items() if n in full} for t, algorithms in setting_tasks.items()
        }
        complete = [t for t, algorithms in aggregated.items() if set(full) <= set(algorithms)]
        seeds = shared_seeds(aggregated, complete) if complete else []
        lines.append("")
        if partial:
            lines += [f"Not in the aggregates yet (on fewer seeds than the others): {', '.join(partial)}.", ""]
        if not seeds:
            lines += ["No task has every method on a shared seed yet: no aggregate.", ""]
            continue
        names = full
        matrices = score_matrices(aggregated, complete, seeds)
        summary, probabilities = aggregates(matrices, reps), _probabilities(matrices, reps)
        lines += [
            f"Aggregates over {len(complete)} tasks x {len(seeds)} seeds (final scores; rliable, 95% CIs):",
            "",
            "| method | IQM | P(> " + SELECTED_BC + ") | P(> bc_all) |",
            "|---|---|---|---|",
        ]
        for name in names:
            iqm = summary[name]["iqm"]
            cells = [f"{iqm[0]:.1f} [{iqm[1]:.1f}, {iqm[2]:.1f}]"]
            for baseline in BASELINES:
                p = probabilities.get((name, baseline))
                cells.append("" if p is None else f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        verdicts = per_task_verdicts(setting_tasks, chosen)
        lines += ["", *per_task_check(setting_tasks, chosen), ""]
        if targets:
            lines += [*target_check(setting, probabilities, verdicts, len(complete)), ""]
        lines += [*curve_changes(setting_tasks), ""]
        lines += [*_weight_table(setting_tasks, chosen), "", *criterion_check(setting_tasks), ""]
        lines += [*checkpoint_check(setting_tasks, chosen, reps), ""]
    return lines


def on_every_seed(tasks: dict[str, dict[str, Records]], names: Sequence[str]) -> tuple[list[str], list[str]]:
    """The methods with as many seeds as the fullest method of every task they ran on, and the others (still
    running): aggregating a method that has fewer would cut every method down to its seeds."""
    most = {task: max(len(runs) for runs in algorithms.values()) for task, algorithms in tasks.items()}
    full = [n for n in names if all(len(a[n]) == most[t] for t, a in tasks.items() if n in a)]
    return full, [n for n in names if n not in full]


def per_task_verdicts(
    tasks: dict[str, dict[str, Records]], chosen: dict[str, dict[str, str]]
) -> dict[str, tuple[float, float, float, str]]:
    """Per task, the selected anchored method against the selected BC on D*: ``(method, BC, BC's spread, verdict)``
    (means of the final scores; the spread is the sample std of the BC's). The LfD(5) target asks for no task
    below it by more than the seeds' spread (verdict "**below**") and for every medium-expert task above it
    (verdict "above"). Where the selection kept BC on D* itself (``chosen``, from ``with_selections``, names a BC
    candidate) the two are the same runs: "tie (BC on D* kept)", which is neither above nor below."""
    verdicts = {}
    for task, algorithms in sorted(tasks.items()):
        if SELECTED_ANCHORED not in algorithms or SELECTED_BC not in algorithms:
            continue
        method = np.array([r["final_score"] for r in algorithms[SELECTED_ANCHORED]], dtype=float)
        bc = np.array([r["final_score"] for r in algorithms[SELECTED_BC]], dtype=float)
        spread = float(np.std(bc, ddof=1)) if len(bc) > 1 else 0.0
        difference = float(method.mean() - bc.mean())
        if chosen[task][SELECTED_ANCHORED] in BC_CANDIDATES:
            verdict = "tie (BC on D* kept)"
        elif difference > 0:
            verdict = "above"
        else:
            verdict = "within the spread" if difference >= -spread else "**below**"
        verdicts[task] = (float(method.mean()), float(bc.mean()), spread, verdict)
    return verdicts


def per_task_check(tasks: dict[str, dict[str, Records]], chosen: dict[str, dict[str, str]]) -> list[str]:
    """:func:`per_task_verdicts` as a Markdown table."""
    rows = [
        f"| {task} | {method:.1f} | {bc:.1f} | {method - bc:+.1f} | {spread:.1f} | {verdict} |"
        for task, (method, bc, spread, verdict) in per_task_verdicts(tasks, chosen).items()
    ]
    if not rows:
        return []
    header = f"| task | {SELECTED_ANCHORED} | {SELECTED_BC} | difference | BC's spread (std) | verdict |"
    return [header, "|---|---|---|---|---|---|", *rows]


# The "beyond the paper" issue's targets for its method (here anchored_selected), per setting: the lowest point
# estimate of P(improvement) over each baseline, and for LfD(5) the per-task conditions.
TARGETS = {"LfD(5)": {SELECTED_BC: 0.6, "bc_all": 0.9}, "LfD(1)": {SELECTED_BC: 0.75, "bc_all": 0.75}}


def target_check(
    setting: str,
    probabilities: dict[tuple[str, str], tuple],
    verdicts: dict[str, tuple[float, float, float, str]],
    n_tasks: int,
) -> list[str]:
    """The issue's targets for ``anchored_selected`` in ``setting``, each with what was measured and whether it is
    met so far (on the ``n_tasks`` tasks aggregated: a verdict is final only once every task is in)."""
    if setting not in TARGETS:
        return []
    rows = []
    for baseline, threshold in TARGETS[setting].items():
        p = probabilities.get((SELECTED_ANCHORED, baseline))
        measured = "no aggregate" if p is None else f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]"
        met = "" if p is None else ("yes" if p[0] >= threshold else "**no**")
        rows.append(f"| P({SELECTED_ANCHORED} > {baseline}) >= {threshold} | {measured} | {met} |")
    if setting == "LfD(5)":
        below = [task for task, v in verdicts.items() if v[3] == "**below**"]
        rows.append(
            f"| no task below {SELECTED_BC} by more than its spread | "
            f"{', '.join(below) or 'none'} below | {'**no**' if below else 'yes'} |"
        )
        expert = {task: v[3] for task, v in verdicts.items() if "medium-expert" in task}
        short = [task for task, verdict in expert.items() if verdict != "above"]
        met = "" if not expert else ("**no**" if short else "yes")
        measured = ", ".join(f"{task}: {verdict}" for task, verdict in expert.items()) or "no medium-expert task yet"
        rows.append(f"| above {SELECTED_BC} on every medium-expert task | {measured} | {met} |")
    return [
        f"The issue's targets for {SELECTED_ANCHORED}, {setting}, over the {n_tasks} tasks so far:",
        "",
        "| target | measured | met so far |",
        "|---|---|---|",
        *rows,
    ]


def curve_change(record: dict) -> float:
    """Final score minus the mean of the same number of evaluations ending at half the budget: near zero where
    the learning curve has flattened (NaN for a curve too short to have two such windows)."""
    scores = [score for _, score in record.get("evaluations", [])]
    window = int(record.get("final_window", 1))
    half = len(scores) // 2
    if half < window:
        return float("nan")
    return float(np.mean(scores[-window:]) - np.mean(scores[half - window : half]))


def curve_changes(tasks: dict[str, dict[str, Records]]) -> list[str]:
    """Per method trained on D, the mean and the largest change of its curves over the second half of the
    budget (over every task and seed): whether the budget let them flatten."""
    rows = []
    for name in TRAINED_ON_D:
        changes = [curve_change(r) for algorithms in tasks.values() for r in algorithms.get(name, [])]
        changes = [c for c in changes if np.isfinite(c)]
        if changes:
            largest = max(changes, key=abs)
            rows.append(f"| {name} | {np.mean(changes):+.1f} | {largest:+.1f} | {len(changes)} |")
    if not rows:
        return []
    header = "| method (trained on D) | mean change over the second half of the budget | largest | runs |"
    return [header, "|---|---|---|---|", *rows]


def within_run_agreement(record: dict) -> float:
    """Spearman's correlation between minus the state distance and the score over one run's evaluations (NaN
    without distances): does the criterion also track the score along a run? Both come from the same
    evaluation episodes, so an episode that falls early counts in both."""
    distances = dict(record.get("state_distance", []))
    pairs = [(-distances[update], score) for update, score in record.get("evaluations", []) if update in distances]
    return spearman(*zip(*pairs)) if len(pairs) > 1 else float("nan")


def criterion_check(tasks: dict[str, dict[str, Records]]) -> list[str]:
    """Per task, how well the selection's criterion orders policies by the return it never reads: Spearman's
    correlation between minus the final state distance and the final score over the runs of CRITERION_RUNS, and
    the median of :func:`within_run_agreement` over the runs of every candidate of the selections."""
    rows = []
    for task, algorithms in sorted(tasks.items()):
        across = [r for name in CRITERION_RUNS for r in algorithms.get(name, []) if r.get("state_distance")]
        along = [within_run_agreement(r) for name in (*BC_CANDIDATES, *ANCHORED_CANDIDATES)
                 for r in algorithms.get(name, [])]  # fmt: skip
        along = [value for value in along if np.isfinite(value)]
        if len(across) > 1 and along:
            rho = spearman([-final_distance(r) for r in across], [r["final_score"] for r in across])
            rows.append(f"| {task} | {rho:.2f} | {len(across)} | {np.median(along):.2f} | {len(along)} |")
    if not rows:
        return []
    header = ("| task | Spearman(-final distance, final score) across runs | runs | median Spearman(-distance, "
              "score) along a run's evaluations | runs |")  # fmt: skip
    return [header, "|---|---|---|---|---|", *rows]


def _weight_table(tasks: dict[str, dict[str, Records]], chosen: dict[str, dict]) -> list[str]:
    """Mean W on D^ and on D*, D*'s share of the loss's weight, of the selected anchored setting, per task; "-"
    where it has no W (the selection kept BC on D*, which gives D* all the weight)."""
    rows = []
    for task, algorithms in sorted(tasks.items()):
        runs = [r for r in algorithms.get(SELECTED_ANCHORED, []) if r.get("weight_statistics")]
        if runs:
            means = [np.mean([r["weight_statistics"].get(key, np.nan) for r in runs]) for key in WEIGHT_KEYS]
            values = " | ".join(f"{value:.3g}" if np.isfinite(value) else "-" for value in means)
            rows.append(f"| {task} | {chosen[task][SELECTED_ANCHORED]} | {values} |")
    if not rows:
        return []
    header = "| task | anchored_selected is | mean W on D^ | mean W on D* | D*'s share of the weight |"
    return [header, "|---|---|---|---|---|", *rows]


def scored_selection(record: dict) -> bool:
    """Whether ``record``'s checkpoint selection covered its whole run (the worker then scored the kept policy)."""
    return "score" in record.get("checkpoint_selection", {})


def checkpoint_scored(record: dict) -> dict:
    """``record`` with the score of the policy its checkpoint selection kept as its final score."""
    return {**record, "final_score": record["checkpoint_selection"]["score"]}


def checkpoint_check(tasks: dict[str, dict[str, Records]], chosen: dict[str, dict], reps: int) -> list[str]:
    """Per task whose runs of both selected methods all carry ``checkpoint_selection``: their final score beside
    the score of the policy kept nearest D* (mean +- std over seeds) and the median update kept; then, over those
    tasks, P(improvement) of the checkpoint-selected methods over the final ones (rliable, 95% CIs). The final
    score and the kept policy's come from different episodes; the last policy's score on the kept policy's
    episodes is beside them, a paired view. Nothing in it changes the benchmark's verdicts: the issue's method
    is the final-score one."""
    methods = (SELECTED_BC, SELECTED_ANCHORED)
    variants: dict[str, dict[str, Records]] = {}
    rows = []
    for task, algorithms in sorted(tasks.items()):
        runs = {name: algorithms.get(name, []) for name in methods}
        if not all(runs.values()) or not all(scored_selection(r) for rs in runs.values() for r in rs):
            continue
        variants[task] = dict(runs)
        for name, records in runs.items():
            kept = [checkpoint_scored(r) for r in records]
            variants[task][CHECKPOINT_SELECTED_LABEL.format(name)] = kept
            final, scored = [r["final_score"] for r in records], [r["final_score"] for r in kept]
            last = [r["checkpoint_selection"].get("last_policy_score", np.nan) for r in records]
            update = np.median([r["checkpoint_selection"]["update"] for r in records])
            rows.append(
                f"| {task} | {name} ({chosen[task][name]}) | {mean_std(final)} | {mean_std(scored)} | "
                f"{np.mean(scored) - np.mean(final):+.1f} | {mean_std(last)} | {update:.0f} |"
            )
    if not rows:
        return []
    lines = [
        "Checkpoint selection (the policy each run kept at its smallest state distance on selection episodes of "
        "its own, scored on episodes no evaluation used):",
        "",
        "| task | method (setting) | final score | checkpoint-selected score | difference | last policy on the "
        "same episodes | median update kept |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]
    seeds = shared_seeds(variants, list(variants))
    if not seeds:
        return lines
    matrices = score_matrices(variants, list(variants), seeds)
    anchored, bc = CHECKPOINT_SELECTED_LABEL.format(SELECTED_ANCHORED), CHECKPOINT_SELECTED_LABEL.format(SELECTED_BC)
    pairs = [(anchored, SELECTED_ANCHORED), (bc, SELECTED_BC), (anchored, SELECTED_BC), (anchored, bc)]
    probabilities = pair_probabilities(matrices, pairs, reps)
    lines += ["", f"Over {len(variants)} tasks x {len(seeds)} seeds:", "", "| P(X > Y) | X | Y |", "|---|---|---|"]
    for x, y in pairs:
        point, low, high = probabilities[(x, y)]
        lines.append(f"| {point:.2f} [{low:.2f}, {high:.2f}] | {x} | {y} |")
    return lines
