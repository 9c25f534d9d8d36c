"""Turn ``runs.jsonl`` into ``<out>/results.md`` and PNG figures in ``<out>/img/`` (``--out`` defaults to docs/).

    python benchmarks/report.py --results results/runs.jsonl --out results/report      # after run_all.py
    python benchmarks/report.py --results results/quick/runs.jsonl --out docs/          # this project's pages
    python benchmarks/report.py --results results/standard/runs.jsonl --out docs/standard

The headline of every table is the final score (mean of the last evaluations, D4RL-normalised x100); the max over
evaluations is shown beside it, labelled as the paper's protocol (docs/index.md, Honesty notes). The paper's
published ADR numbers are put beside ours, marked as measured on D4RL data (and as maxima over training), which
ours is not.
Aggregates over tasks: IQM and mean with 95% stratified-bootstrap confidence intervals and the probability of
improvement of ADR over every other algorithm (rliable's method; see :func:`interval_engine`).
"""

from __future__ import annotations

# ruff: noqa: E402 (the benchmark helpers are imported after putting this folder on sys.path)
import argparse
import datetime
import hashlib
import json
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bench_config import (
    CONFIG_DIR,
    Config,
    ConfigError,
    load_config,
    run_key,
    select_plan,
)
from _bench_io import atomic_write_text, machine, read_records

from sb3_adr.cli import DefaultsHelpFormatter

MAX_LABEL = "max over training (paper's protocol)"
Records = list[dict[str, Any]]
GroupKey = tuple[str, str, str]  # (profile, source, budget as canonical JSON)


# ------------------------------------------------------------------------------------------------ grouping
def record_key(record: dict) -> str:
    """A record's run key (``run_key``; rebuilt from its fields for records written without one)."""
    if record.get("key"):
        return record["key"]
    return run_key(record["profile"], record.get("source", "?"), record["task"], record["algorithm"], record["seed"])


def latest_records(records: Records) -> Records:
    """One record per run key: the one that finished last (of equal times, the last written). Apply it after
    ``split_by_data``: a key's records on two datasets are two runs, not a rerun (an old-data record written
    after the new one must not hide it)."""
    latest: dict[str, dict] = {}
    for record in records:
        key = record_key(record)
        if key not in latest or _finished_at(record) >= _finished_at(latest[key]):
            latest[key] = record
    return list(latest.values())


def _data(record: dict) -> tuple[Any, Any, Any]:
    """The data a run learnt from: D^'s id, the demonstrations' id and how many of their episodes (D*)."""
    return record.get("dataset"), record.get("demonstrations"), record.get("n_demos")


def _fingerprints(record: dict) -> tuple[Any, Any]:
    return record.get("dataset_fingerprint"), record.get("demonstrations_fingerprint")


def same_data(a: dict, b: dict) -> bool:
    """Whether two records saw the same datasets: same ids and, where both carry them, same fingerprints
    (records written before fingerprints were recorded count as the same data as their ids)."""
    fa, fb = _fingerprints(a), _fingerprints(b)
    return _data(a) == _data(b) and (None in fa or None in fb or fa == fb)


def split_by_data(records: Records, config: Config | None = None) -> tuple[Records, Records]:
    """(kept, left out): per (profile, source, task), the records on one data, and those on other data (the task's
    datasets were remade since, e.g. as ``-v1``): one table row never mixes two datasets.

    The data kept is the one the task names now in ``config`` when it has runs on it (a run of an old process that
    lands later does not bring the old data back), otherwise that of the task's most recent run.
    """
    planned = _planned_data_of(config, {(r["profile"], r.get("source")) for r in records}) if config else {}

    def task_of(record: dict) -> tuple:
        return record["profile"], record.get("source"), record["task"]

    def rank(record: dict) -> tuple:  # fingerprinted records next: one without them matches any fingerprint
        on_planned = _data(record) == planned.get(task_of(record))
        return on_planned, record.get("dataset_fingerprint") is not None, _finished_at(record)

    newest: dict[tuple, dict] = {}
    for record in records:
        current = newest.get(task_of(record))
        if current is None or rank(record) >= rank(current):
            newest[task_of(record)] = record
    kept = [record for record in records if same_data(record, newest[task_of(record)])]
    left_out = [record for record in records if not same_data(record, newest[task_of(record)])]
    return kept, left_out


def _planned_data_of(config: Config, slices: set[tuple[str, Any]]) -> dict[tuple, tuple]:
    """``{(profile, source, task): (dataset, demonstrations, n_demos)}`` the config plans now, for these slices."""
    planned = {}
    for profile, source in slices:
        try:
            data = planned_data(config, profile, source)
        except ConfigError:  # a profile or source this config does not define
            continue
        planned.update({(profile, source, task): value for task, value in data.items()})
    return planned


def _finished_at(record: dict) -> datetime.datetime:
    """When a run finished (its ``finished_at``, any UTC offset); records without one count as oldest."""
    try:
        return datetime.datetime.strptime(record["finished_at"], "%Y-%m-%dT%H:%M:%S%z")
    except (KeyError, TypeError, ValueError):
        return datetime.datetime.min.replace(tzinfo=datetime.timezone.utc)


def left_out_note(left_out: Records) -> list[str]:
    """The line saying which runs ``split_by_data`` left out, and why (none: no line)."""
    if not left_out:
        return []
    counts: dict[tuple, int] = defaultdict(int)
    for record in left_out:
        dataset, demonstrations, n_demos = (str(value) for value in _data(record))
        fingerprint = record.get("dataset_fingerprint")
        counts[(record["task"], dataset, demonstrations, n_demos, str(fingerprint) if fingerprint else "")] += 1
    parts = [
        f"{task}: {n} on `{dataset}` / `{demos}` (D* = {n_demos} episodes"
        + (f", fingerprint `{fingerprint}`)" if fingerprint else ")")
        for (task, dataset, demos, n_demos, fingerprint), n in sorted(counts.items())
    ]
    return [
        f"- **Left out**: {len(left_out)} runs on other data than their task's rows show ({'; '.join(parts)}): "
        "the task was run since on other datasets (new ids, or a dataset remade under the same id; see "
        "docs/datasets.md), and a table row never mixes two datasets. The records stay in runs.jsonl."
    ]


def budget_id(budget: dict[str, Any]) -> str:
    """A budget as canonical JSON (a record's, or ``Profile.budget()``: tuples and lists write the same)."""
    return json.dumps(budget, sort_keys=True)


def current_budget_id(config: Config, profile: str) -> str | None:
    return budget_id(config.profiles[profile].budget()) if profile in config.profiles else None


def group_records(records: Records) -> dict[GroupKey, dict[str, dict[str, Records]]]:
    """``{(profile, source, budget): {task: {algorithm: [records sorted by seed]}}}``.

    The budget is part of the key so that runs made before a profile's numbers were edited (run_all.py keeps
    them, with a warning) are never averaged with the runs made after.
    """
    groups: dict[GroupKey, dict[str, dict[str, Records]]] = defaultdict(lambda: defaultdict(dict))
    for record in latest_records(records):
        group = groups[(record["profile"], record.get("source", "?"), budget_id(record.get("budget", {})))]
        group = group[record["task"]]
        group.setdefault(record["algorithm"], []).append(record)
    for tasks in groups.values():
        for algorithms in tasks.values():
            for runs in algorithms.values():
                runs.sort(key=lambda r: r["seed"])
    return groups


def algorithm_order(config: Config, names: set[str] | list[str]) -> list[str]:
    known = [name for name in config.algorithms if name in names]
    return known + sorted(set(names) - set(known))


def aliases(config: Config) -> dict[str, str]:
    """``{algorithm that is run: the names it also stands for}`` (``same_as`` in algorithms.yaml)."""
    names: dict[str, list[str]] = defaultdict(list)
    for algorithm in config.algorithms.values():
        if algorithm.same_as is not None:
            names[algorithm.same_as].append(algorithm.name)
    return {name: ", ".join(sorted(others)) for name, others in names.items()}


def display_name(algorithm: str, config: Config) -> str:
    """The name in tables: ``bc_all (= adr_no_dwr)`` for an algorithm that other names are run as."""
    also = aliases(config).get(algorithm)
    return f"{algorithm} (= {also})" if also else algorithm


def mean_std(values: Sequence[float], digits: int = 1) -> str:
    """Mean ± sample standard deviation (ddof=1) over seeds; the mean alone for one seed."""
    if len(values) == 0:
        return "-"
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1):.{digits}f}"


def published(config: Config, task: str) -> tuple[float, float] | None:
    value = config.published.get("adr", {}).get(task)
    return None if value is None else (float(value[0]), float(value[1]))


def published_cell(paper: tuple[float, float]) -> str:
    """The paper's number as our tables show it: its mean ± its (population) std over seeds."""
    return f"{paper[0]:.1f} ± {paper[1]:.1f}"


def paper_objective_algorithm(config: Config, source: str, task: str) -> str:
    """Which of our algorithms the paper's number was produced with (its objective on this task)."""
    definition = config.tasks.get((task, source))
    objective = definition.paper_objective if definition is not None else "upper_bound"
    return "adr_weighted" if objective == "weighted" else "adr_upper_bound"


# ------------------------------------------------------------------------------------------------ tables
def _final_window(runs: Records) -> int:
    return int(runs[0].get("final_window", 5))


def task_table(config: Config, source: str, task: str, algorithms: dict[str, Records]) -> list[str]:
    """The per-task table: final score (headline), max over training, and the paper's number beside ADR's row."""
    window = _final_window(next(iter(algorithms.values())))
    has_success = any("final_success_rate" in r for runs in algorithms.values() for r in runs)
    paper = published(config, task)
    paper_row = paper_objective_algorithm(config, source, task)
    header = ["algorithm", f"final score (mean of last {window} evals)", MAX_LABEL]
    header += ["final success rate"] if has_success else []
    header += ["action MSE on D* states", "seeds", "s per run", "paper ADR (published; D4RL data, max over training)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name in algorithm_order(config, set(algorithms)):
        runs = algorithms[name]
        row = [
            display_name(name, config),
            mean_std([r["final_score"] for r in runs]),
            mean_std([r["max_score"] for r in runs]),
        ]
        if has_success:
            row.append(mean_std([r["final_success_rate"] for r in runs if "final_success_rate" in r], 2))
        row.append(mean_std([r["demo_action_mse"] for r in runs if "demo_action_mse" in r], 3))
        row.append(",".join(str(r["seed"]) for r in runs))
        row.append(f"{np.mean([r['wall_s'] for r in runs]):.0f}")
        row.append(published_cell(paper) if paper is not None and name == paper_row else "")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def overview_table(config: Config, tasks: dict[str, dict[str, Records]], key: str = "final_score") -> list[str]:
    """Tasks x algorithms, mean ± std over seeds of ``key``; the paper's ADR number in the last column.

    A cell with fewer seeds than the table's fullest cell says how many it has (``(n=1)``).
    """
    names = algorithm_order(config, {a for algorithms in tasks.values() for a in algorithms})
    most = max(len(runs) for algorithms in tasks.values() for runs in algorithms.values())
    header = ["task", *[display_name(n, config) for n in names], "paper ADR (published, D4RL, max)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def cell(runs: Records | None) -> str:
        if not runs:
            return "-"
        return mean_std([r[key] for r in runs]) + (f" (n={len(runs)})" if len(runs) < most else "")

    for task, algorithms in tasks.items():
        cells = [cell(algorithms.get(n)) for n in names]
        paper = published(config, task)
        lines.append("| " + " | ".join([task, *cells, f"{paper[0]:.1f}" if paper else "-"]) + " |")
    return lines


def summary_markdown(records: Records, profile: str, source: str, config: Config | None = None) -> str:
    """The small table ``run_all.py`` prints and saves as ``<out>/summary.md``."""
    config = config or load_config()
    groups = group_records(split_by_data(records, config)[0])
    keys = [k for k in groups if k[:2] == (profile, source)]
    current = current_budget_id(config, profile)
    earlier = []
    if current is not None:  # runs of an earlier budget are not this profile's any more
        earlier = [k for k in keys if k[2] != current]
        keys = [k for k in keys if k[2] == current]
    tasks = groups[keys[-1]] if keys else None
    if not tasks:
        old = sum(len(runs) for k in earlier for algorithms in groups[k].values() for runs in algorithms.values())
        note = f" ({old} runs of an earlier budget are in runs.jsonl: report.py shows them apart)" if old else ""
        return f"No finished runs of the current budget of profile {profile!r}, source {source!r} yet{note}."
    window = _final_window(next(iter(next(iter(tasks.values())).values())))
    lines = [
        f"## Results: profile `{profile}`, source `{source}`",
        "",
        f"Final score = mean normalised score (x100) of the last {window} evaluations, mean ± std over seeds "
        f"(the headline). `max` = {MAX_LABEL}. Paper numbers: published ADR, D4RL data, max over training.",
        "",
        "| task | algorithm | final score | max | seeds |",
        "|---|---|---|---|---|",
    ]
    for task, algorithms in tasks.items():
        for name in algorithm_order(config, set(algorithms)):
            runs = algorithms[name]
            final, best = mean_std([r["final_score"] for r in runs]), mean_std([r["max_score"] for r in runs])
            lines.append(f"| {task} | {display_name(name, config)} | {final} | {best} | {len(runs)} |")
        paper = published(config, task)
        if paper is not None:
            lines.append(f"| {task} | paper ADR (published) | - | {published_cell(paper)} | - |")
    lines += ["", "Full report: `python benchmarks/report.py --results <out>/runs.jsonl --out <out>/report`."]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------ aggregates
def shared_seeds(tasks: dict[str, dict[str, Records]], task_names: Sequence[str]) -> list[int]:
    """The seeds that every algorithm has a run of on every one of ``task_names``."""
    seed_sets = [{r["seed"] for r in runs} for t in task_names for runs in tasks[t].values()]
    return sorted(set.intersection(*seed_sets)) if seed_sets else []


def aggregate_algorithms(tasks: dict[str, dict[str, Records]]) -> tuple[list[str], list[str]]:
    """The algorithms the aggregates compare, and those left out because they ran on too few tasks.

    Aggregates need every algorithm on the same tasks, so one algorithm run on a few tasks only (a one-off
    ``--algorithms X --tasks T``) would shrink them to those tasks: while fewer than half the tasks are common to
    all, the algorithm with the fewest tasks is left out (and named). A task still being run (some algorithms
    done) only drops that task.
    """
    coverage = defaultdict(set)
    for task, algorithms in tasks.items():
        for name in algorithms:
            coverage[name].add(task)
    kept, dropped = sorted(coverage), []
    while len(kept) > 1 and 2 * len(set.intersection(*(coverage[a] for a in kept))) < len(tasks):
        fewest = min(kept, key=lambda name: (len(coverage[name]), name))
        kept.remove(fewest)
        dropped.append(fewest)
    return kept, dropped


def aggregate_slices(tasks: dict[str, dict[str, Records]]) -> list[tuple[list[str], list[int]]]:
    """The (tasks, seeds) blocks the aggregates are computed on: complete for every algorithm of ``tasks``.

    First the widest block: every task all of them have, on the seeds they all share there. Then, if another seed
    set gives more runs, the deepest block: of the seed sets the tasks share (at least 2 seeds), the one that
    maximises tasks x seeds (ties: more tasks), on every task that has it; while seeds are still being run this
    is the block with informative confidence intervals. Blocks without a shared seed are left out.
    """
    names = {a for algorithms in tasks.values() for a in algorithms}
    common = [t for t, algorithms in tasks.items() if names <= set(algorithms)]
    if not common:
        return []
    slices = [(common, shared_seeds(tasks, common))]
    per_task = {t: shared_seeds(tasks, [t]) for t in common}

    def block(seeds: list[int]) -> tuple[list[str], list[int]]:
        return [t for t in common if set(seeds) <= set(per_task[t])], seeds

    candidates = [block(seeds) for seeds in {tuple(v): list(v) for v in per_task.values() if len(v) > 1}.values()]
    if candidates:
        deep = max(candidates, key=lambda b: (len(b[0]) * len(b[1]), len(b[0])))
        if len(deep[0]) * len(deep[1]) > len(common) * len(slices[0][1]):
            slices.append(deep)
    return [(task_names, seeds) for task_names, seeds in slices if seeds]


def score_matrices(
    tasks: dict[str, dict[str, Records]], task_names: Sequence[str], seeds: Sequence[int]
) -> dict[str, np.ndarray]:
    """``(n_seeds, n_tasks)`` final scores per algorithm on the given block (see :func:`aggregate_slices`)."""
    names = {a for t in task_names for a in tasks[t]}
    matrices = {}
    for name in names:
        by_seed = [{r["seed"]: r["final_score"] for r in tasks[t][name]} for t in task_names]
        matrices[name] = np.array([[scores[s] for scores in by_seed] for s in seeds], dtype=float)
    return matrices


def _stratified_bootstrap(
    arrays: Sequence[np.ndarray], statistic: Callable[..., np.ndarray], reps: int, seed: int
) -> np.ndarray:
    """rliable's stratified bootstrap: runs are resampled with replacement within each task, independently."""
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(reps):
        resampled = [a[rng.integers(0, a.shape[0], size=a.shape), np.arange(a.shape[1])] for a in arrays]
        samples.append(np.atleast_1d(statistic(*resampled)))
    return np.array(samples)


def _own_intervals(score_dict: dict, func: Callable, reps: int) -> tuple[dict, dict]:
    points, intervals = {}, {}
    for name, value in score_dict.items():
        arrays = list(value) if isinstance(value, tuple) else [value]
        points[name] = np.atleast_1d(func(*arrays))
        samples = _stratified_bootstrap(arrays, func, reps, seed=0)
        intervals[name] = np.percentile(samples, [2.5, 97.5], axis=0)
    return points, intervals


def interval_engine() -> tuple[str, Callable[[dict, Callable, int], tuple[dict, dict]]]:
    """rliable's ``get_interval_estimates`` when it works here, else the same method implemented above.

    rliable 1.2's bootstrap builds on ``arch``: arch 7.2 fails to import with pandas 3, and arch 8 renamed the
    ``random_state`` argument rliable passes. Both engines give percentile 95% CIs of a stratified bootstrap.
    """
    try:
        from rliable import library

        def engine(score_dict: dict, func: Callable, reps: int) -> tuple[dict, dict]:
            # rliable 1.2 draws its resamples from the global np.random (its random_state argument reaches only
            # arch, which its bootstraps bypass): seed it for each entry, so that a regenerated report prints the
            # same intervals and an entry's interval does not depend on the others; the caller's state is restored.
            state = np.random.get_state()
            points, intervals = {}, {}
            try:
                for key, value in score_dict.items():
                    np.random.seed(0)
                    point, interval = library.get_interval_estimates({key: value}, func, reps=reps)
                    points[key], intervals[key] = point[key], interval[key]
            finally:
                np.random.set_state(state)
            return points, intervals

        engine({"probe": np.ones((2, 2))}, lambda x: np.array([x.mean()]), 5)
        return "rliable.library.get_interval_estimates", engine
    except Exception as error:  # arch missing or broken (ImportError; TypeError at call time); rliable.metrics,
        # which aggregates and improvements use, needs only scipy, and rliable is in the bench extra
        return f"stratified bootstrap implemented in report.py (rliable.library unusable: {type(error).__name__})", (
            _own_intervals
        )


def aggregates(matrices: dict[str, np.ndarray], reps: int, engine: Callable) -> dict[str, dict[str, tuple]]:
    """IQM and mean of the final scores with 95% CIs, per algorithm."""
    from rliable import metrics

    def func(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])

    points, intervals = engine(matrices, func, reps)
    return {
        name: {
            "iqm": (points[name][0], intervals[name][0][0], intervals[name][1][0]),
            "mean": (points[name][1], intervals[name][0][1], intervals[name][1][1]),
        }
        for name in matrices
    }


def improvements(
    matrices: dict[str, np.ndarray], reps: int, engine: Callable, adr: Sequence[str]
) -> list[tuple[str, str, tuple]]:
    """P(X > Y) with a 95% CI, for X in the ``adr`` algorithms and every other algorithm Y (two ADR algorithms are
    compared once: P(Y > X) is 1 - P(X > Y))."""
    from rliable import metrics

    def compared(x: str, y: str) -> bool:
        return y != x and not (y in adr and adr.index(y) < adr.index(x))

    pairs = {f"{x},{y}": (matrices[x], matrices[y]) for x in adr if x in matrices for y in matrices if compared(x, y)}
    if not pairs:
        return []
    points, intervals = engine(pairs, metrics.probability_of_improvement, reps)
    return [
        (*pair.split(","), (float(np.ravel(points[pair])[0]), *[float(np.ravel(v)[0]) for v in intervals[pair]]))
        for pair in pairs
    ]


# ------------------------------------------------------------------------------------------------ figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(config: Config, source: str, tasks: dict[str, dict[str, Records]], path: Path) -> None:
    """Normalised score against policy updates per task: mean over seeds, band = ± sample std over seeds."""
    plt = _plt()
    n = len(tasks)
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    for ax, (task, algorithms) in zip(axes.flat, tasks.items(), strict=False):
        for name in algorithm_order(config, set(algorithms)):
            curves = [np.array(r["evaluations"], dtype=float) for r in algorithms[name]]
            length = min(len(c) for c in curves)
            updates = curves[0][:length, 0]
            scores = np.stack([c[:length, 1] for c in curves])
            mean = scores.mean(0)
            (line,) = ax.plot(updates, mean, label=display_name(name, config), lw=1.4)
            if len(curves) > 1:
                std = scores.std(0, ddof=1)
                ax.fill_between(updates, mean - std, mean + std, color=line.get_color(), alpha=0.15)
        paper = published(config, task)
        if paper is not None:
            ax.axhline(paper[0], color="grey", ls=":", lw=1, label="paper ADR (D4RL, max over training)")
        ax.set_title(f"{task} ({source})")
        ax.set_xlabel("policy updates")
        ax.set_ylabel("normalised score")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_aggregates(config: Config, aggregated: dict, improved: list, path: Path, runs_per_task: int) -> None:
    """IQM and mean with their 95% CIs per algorithm, and the probabilities of improvement of ADR.

    With one run per task the intervals have no width (the bootstrap resamples runs within tasks): the points
    are drawn alone.
    """
    plt = _plt()
    names = list(aggregated)
    interval = "95% CI" if runs_per_task > 1 else "no CI: 1 run per task"
    fig, axes = plt.subplots(1, 3, figsize=(15, 0.45 * max(len(names), len(improved)) + 1.8))
    for ax, metric in zip(axes[:2], ("iqm", "mean"), strict=True):
        points = np.array([aggregated[n][metric] for n in names])
        ax.errorbar(
            points[:, 0],
            range(len(names)),
            xerr=[points[:, 0] - points[:, 1], points[:, 2] - points[:, 0]],
            fmt="o",
            capsize=3,
        )
        ax.set_yticks(range(len(names)), [display_name(n, config) for n in names], fontsize=8)
        ax.set_xlabel(f"{metric.upper() if metric == 'iqm' else 'mean'} final normalised score ({interval})")
        ax.grid(alpha=0.3)
    ax = axes[2]
    if improved:
        values = np.array([v for _, _, v in improved])
        errors = [values[:, 0] - values[:, 1], values[:, 2] - values[:, 0]]
        ax.errorbar(values[:, 0], range(len(improved)), xerr=errors, fmt="o", capsize=3, color="tab:green")
        ax.set_yticks(range(len(improved)), [f"P({x} > {display_name(y, config)})" for x, y, _ in improved], fontsize=7)
        ax.axvline(0.5, color="grey", ls=":")
        ax.set_xlim(0, 1)
    ax.set_xlabel(
        f"probability of improvement P(X > Y) ({interval})" if runs_per_task > 1 else "P(X > Y) (no CI: 1 run per task)"
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _actions(out_dir: Path, record: dict[str, Any]) -> Any:
    """The record's saved actions (``actions_file``, an .npz next to runs.jsonl), or ``None`` where it is missing:
    run_all.py writes them beside its runs.jsonl, and a copied or committed runs.jsonl comes without them."""
    path = out_dir / record["actions_file"] if "actions_file" in record else None
    return np.load(path) if path is not None and path.is_file() else None


def _first_actions(out_dir: Path, records: Records) -> tuple[dict[str, Any], Any] | None:
    """The first record whose actions file is there, with its actions."""
    return next(((r, actions) for r in records if (actions := _actions(out_dir, r)) is not None), None)


def _adr_actions_files_missing(config: Config, out_dir: Path, tasks: dict[str, dict[str, Records]]) -> bool:
    """Whether the t-SNE figure is missing for want of files: ADR runs that name an actions file, none there."""
    adr_runs = [r for algorithms in tasks.values() for a in config.adr_algorithms for r in algorithms.get(a, [])]
    named = [r for r in adr_runs if "actions_file" in r]
    return bool(named) and _first_actions(out_dir, named) is None


def _tsne_groups(
    config: Config, out_dir: Path, algorithms: dict[str, Records], n_points: int
) -> dict[str, np.ndarray] | None:
    """Expert actions and the actions of ADR (and BC on D) on the same expert states, for one seed: the first ADR
    run whose actions file is there."""
    adr = next((a for a in config.adr_algorithms if a in algorithms), None)
    if adr is None:
        return None
    found = _first_actions(out_dir, algorithms[adr])
    if found is None:
        return None
    record, data = found
    groups = {"expert (D*)": data["expert_actions"], display_name(adr, config): data["policy_actions"]}
    bc = _first_actions(out_dir, [r for r in algorithms.get("bc_all", []) if r["seed"] == record["seed"]])
    if bc is not None:
        groups[display_name("bc_all", config)] = bc[1]["policy_actions"]
    per_group = max(2, min(len(data["expert_actions"]), n_points // len(groups)))
    rng = np.random.default_rng(0)
    index = rng.choice(len(data["expert_actions"]), size=per_group, replace=False)
    return {name: actions[index] for name, actions in groups.items()}


def plot_action_tsne(
    config: Config, out_dir: Path, tasks: dict[str, dict[str, Records]], path: Path, n_points: int
) -> bool:
    """The paper's Figure 2 analogue: t-SNE of actions on the expert states, with a KDE of each group."""
    from scipy.stats import gaussian_kde
    from sklearn.manifold import TSNE

    panels = [
        (task, g) for task, algorithms in tasks.items() if (g := _tsne_groups(config, out_dir, algorithms, n_points))
    ]
    panels = panels[:4]
    if not panels:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.4), squeeze=False)
    for ax, (task, groups) in zip(axes.flat, panels, strict=True):
        stacked = np.concatenate(list(groups.values()))
        perplexity = float(min(30.0, max(2.0, (len(stacked) - 1) / 4)))
        tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", max_iter=500, n_jobs=1, random_state=0)
        embedded = tsne.fit_transform(stacked)
        start = 0
        for name, actions in groups.items():
            points = embedded[start : start + len(actions)]
            start += len(actions)
            scatter = ax.scatter(points[:, 0], points[:, 1], s=4, alpha=0.35, label=name)
            _kde_contour(ax, points, scatter.get_facecolor()[0], gaussian_kde)
        ax.set_title(f"{task}: actions on expert states (t-SNE)", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(fontsize=7, markerscale=3)  # on every panel: panels can hold different groups (BC on D or not)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _kde_contour(ax, points: np.ndarray, color, gaussian_kde) -> None:
    if len(points) < 5 or np.linalg.matrix_rank(points - points.mean(0)) < 2:
        return
    kde = gaussian_kde(points.T)
    low, high = points.min(0), points.max(0)
    xs, ys = np.meshgrid(np.linspace(low[0], high[0], 80), np.linspace(low[1], high[1], 80))
    density = kde(np.vstack([xs.ravel(), ys.ravel()])).reshape(xs.shape)
    ax.contour(xs, ys, density, levels=4, colors=[color], linewidths=0.9)


# ------------------------------------------------------------------------------------------------ markdown
def _mean_final(runs: Records, seeds: set[int]) -> float:
    return float(np.mean([r["final_score"] for r in runs if r["seed"] in seeds]))


def _comparison(config: Config, tasks: dict[str, dict[str, Records]], adr: str, baseline: str) -> str | None:
    """One sentence: on how many tasks ``adr``'s mean final score beats ``baseline``'s, and where it does not.

    Each task is compared on the seeds both have (like for like: a 4-seed mean is not set against one seed), so
    a detail's numbers can differ from the tables' when one of the two has more seeds; it then names the seeds.
    """
    compared = {}
    for task, algorithms in tasks.items():
        if adr in algorithms and baseline in algorithms:
            seeds = {r["seed"] for r in algorithms[adr]} & {r["seed"] for r in algorithms[baseline]}
            if seeds:
                compared[task] = seeds
    if not compared:
        return None

    def scores(task: str) -> tuple[float, float]:
        seeds = compared[task]
        return _mean_final(tasks[task][adr], seeds), _mean_final(tasks[task][baseline], seeds)

    def partial(task: str) -> bool:
        return len(compared[task]) < max(len(tasks[task][adr]), len(tasks[task][baseline]))

    def detail(task: str) -> str:
        ours, theirs = scores(task)
        seeds = sorted(compared[task])
        on_seeds = f", seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}" if partial(task) else ""
        digits = 1 if f"{ours:.1f}" != f"{theirs:.1f}" else 2  # "44.5 vs 44.5" would hide which is higher
        return f"{task} ({ours:.{digits}f} vs {theirs:.{digits}f}{on_seeds})"

    worse = [t for t in compared if scores(t)[0] <= scores(t)[1]]
    sentence = (
        f"- `{adr}` has a higher mean final score than `{display_name(baseline, config)}` on "
        f"{len(compared) - len(worse)} of {len(compared)} tasks (each on the seeds both have)"
    )
    if worse:
        sentence += f"; it does **not** beat it on: {', '.join(detail(t) for t in worse)}"
    partial_wins = [t for t in compared if t not in worse and partial(t)]
    if partial_wins:  # the tables' means are over more seeds there and may read the other way
        sentence += f"; wins on fewer seeds than the tables show: {', '.join(detail(t) for t in partial_wins)}"
    return sentence + "."


def findings(config: Config, tasks: dict[str, dict[str, Records]], oracles: Sequence[str] = ()) -> list[str]:
    """Plain statements read off the numbers: where ADR beats BC and where it does not, the protocol gap, and
    where ADR stands against the ``oracles`` (offline RL with the true rewards: context, not a comparator)."""
    imitation = {task: {a: r for a, r in algorithms.items() if a not in oracles} for task, algorithms in tasks.items()}
    lines = [
        sentence
        for adr in config.adr_algorithms
        for baseline in ("bc_all", "bc_demos")
        if (sentence := _comparison(config, imitation, adr, baseline)) is not None
    ]
    lines += [
        sentence.replace(f"`{oracle}`", f"`{oracle}` (oracle: true rewards)")
        for adr in config.adr_algorithms
        for oracle in oracles
        if (sentence := _comparison(config, tasks, adr, oracle)) is not None
    ]
    gaps = [r["max_score"] - r["final_score"] for a in imitation.values() for runs in a.values() for r in runs]
    if gaps:
        lines.append(
            f"- The max over training exceeds the final score by {np.mean(gaps):.1f} points on average "
            f"(up to {np.max(gaps):.1f}) over all imitation runs: the paper's protocol reports the optimistic number."
        )
    cells = [len(runs) for a in tasks.values() for runs in a.values()]
    few = sum(n < 3 for n in cells)
    if few:
        lines.append(
            f"- {few} of {len(cells)} (task, algorithm) cells have fewer than 3 seeds: read those as trends, not as "
            "evidence."
        )
    return lines


def _as_printed(value: float | None) -> str:
    """A number of the paper's tables as it prints them: one decimal, two where it gives two, "-" for none."""
    if value is None:
        return "-"
    return f"{value:.1f}" if round(value, 1) == value else f"{value:.2f}"


def paper_tables(config: Config, source: str, tasks: dict[str, dict[str, Records]]) -> list[str]:
    """The paper's result tables cut to the tasks of these runs: its other methods' numbers (published.yaml's
    ``other_methods``), its ADR, and our ADR with the paper's objective, under its protocol (max over training)
    and ours (final score). Without these columns a reader cannot see where ADR's numbers stand in the paper."""
    lines: list[str] = []
    for table in config.published.get("other_methods", {}).values():
        rows = [task for task in tasks if task in table["rows"]]
        if not rows:
            continue
        header = ["task", *table["columns"], "paper ADR", f"ours: ADR, {MAX_LABEL}", "ours: ADR, final score"]
        lines += [f"From {table['caption']}:", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for task in rows:
            paper = published(config, task)
            ours = tasks[task].get(paper_objective_algorithm(config, source, task), [])
            cells = [_as_printed(value) for value in table["rows"][task]]
            cells.append(published_cell(paper) if paper else "-")
            cells += [mean_std([r["max_score"] for r in ours]), mean_std([r["final_score"] for r in ours])]
            lines.append("| " + " | ".join([task, *cells]) + " |")
        lines.append("")
    if not lines:
        return []
    weighted = [task for task in tasks if paper_objective_algorithm(config, source, task) == "adr_weighted"]
    objective = "`adr_upper_bound`" + (
        f" (`adr_weighted` on {', '.join(weighted)}, where the paper used that objective)" if weighted else ""
    )
    return [
        "### The paper's tables, with ours beside them",
        "",
        f"Ours: ADR = {objective}, mean ± std over seeds. The paper's numbers were measured on D4RL's "
        "datasets and envs, ours on the datasets of the per-task sections, and the paper's ADR column is a max over "
        "training: compare ours under the same protocol (max over training), and read the rest as context, not "
        "as a ranking.",
        "",
        *lines,
    ]


def _in_config_order(config: Config, source: str, tasks: dict[str, dict[str, Records]]) -> dict:
    """Tasks in the order of the config's task lists (hopper's three, then halfcheetah's, ...), not in the order
    their first runs happened to finish; tasks the config does not list come last, as they came."""
    names = [name for name, task_source in config.tasks if task_source == source]
    order = {name: index for index, name in enumerate(names)}
    return dict(sorted(tasks.items(), key=lambda item: order.get(item[0], len(order))))


def _group_section(
    config: Config, key: GroupKey, tasks: dict, out_dir: Path, img_dir: Path, options: argparse.Namespace
) -> list[str]:
    profile, source, budget_json = key
    tasks = _in_config_order(config, source, tasks)
    budget = json.loads(budget_json)
    known = profile in config.profiles
    current = budget_json == current_budget_id(config, profile)
    recorded = bool(budget)
    stem = f"{profile}__{source}" + ("" if current else "__" + hashlib.sha1(budget_json.encode()).hexdigest()[:8])
    title = f"## Profile `{profile}`, source `{source}`"
    if not recorded:
        title += " (records without a budget)"
    elif known and not current:
        title += " (records of an earlier budget, not the profile's current one)"
    lines = [title, ""]
    if current:
        lines += [config.profiles[profile].description, ""]
        lines += _progress(config, profile, source, tasks)
    if recorded:
        lines += [
            f"Budget: {budget.get('density_steps')} steps per density estimator, {budget.get('updates')} policy "
            f"updates (batch {budget.get('batch_size')}), {budget.get('eval_episodes')} episodes every "
            f"{budget.get('eval_every')} updates; final score = mean of the last {budget.get('final_window')} "
            "evaluations.",
            "",
        ]
    on_current_data, superseded = split_superseded(config, profile, source, tasks) if current else (tasks, [])
    oracles = [a for a in algorithm_order(config, _names(tasks)) if _is_oracle(config, a)]
    lines += [
        "### Final score, mean ± std over seeds (the headline)",
        "",
        *overview_table(config, tasks),
        "",
        f"### {MAX_LABEL[0].upper() + MAX_LABEL[1:]}, mean ± std over seeds",
        "",
        *overview_table(config, tasks, key="max_score"),
        "",
        *paper_tables(config, source, tasks),
        "### What the numbers say",
        "",
        *_superseded_note(superseded),
        *findings(config, on_current_data, oracles),
        "",
    ]
    lines += _aggregate_section(config, on_current_data, img_dir, stem, options)
    plot_curves(config, source, tasks, img_dir / f"curves_{stem}.png")
    lines += ["### Learning curves", "", f"![learning curves](img/curves_{stem}.png)", ""]
    if plot_action_tsne(config, out_dir, tasks, img_dir / f"actions_tsne_{stem}.png", options.tsne_points):
        lines += [
            "### Actions on the expert states (the paper's Figure 2 analogue)",
            "",
            "t-SNE of the expert's actions and of the policies' actions on the same expert states (seed of the "
            "first ADR run), with a Gaussian KDE of each group; `action MSE on D* states` in the tables is the "
            "same comparison as a number.",
            "",
            f"![actions t-SNE](img/actions_tsne_{stem}.png)",
            "",
        ]
    elif _adr_actions_files_missing(config, out_dir, tasks):
        lines += [
            "### Actions on the expert states (the paper's Figure 2 analogue)",
            "",
            f"Not drawn: it needs the ADR runs' actions files (`actions/*.npz` beside the runs.jsonl that "
            f"run_all.py wrote), and none of them is in `{out_dir}/actions/`. They are committed with the records "
            "since 2026-12-18; runs made before have them only on the machine that made them. Run the report on "
            "run_all.py's own output folder to draw it.",
            "",
        ]
    lines += ["### Per task", ""]
    for task, algorithms in tasks.items():
        runs = [r for records in algorithms.values() for r in records]
        record = next((r for r in runs if r.get("dataset_fingerprint")), runs[0])
        with_fingerprints = sum(bool(r.get("dataset_fingerprint")) for r in runs)
        fingerprints = (
            f" (fingerprints `{record['dataset_fingerprint']}`, `{record.get('demonstrations_fingerprint')}`"
            + (
                f" on {with_fingerprints} of {len(runs)} runs; the others predate fingerprints and match by id)"
                if with_fingerprints < len(runs)
                else ")"
            )
            if with_fingerprints
            else ""
        )
        lines += [
            f"#### {task}",
            "",
            f"D^ = `{record['dataset']}`, D* = the {record['n_demos']} best episodes of `{record['demonstrations']}`"
            f"{fingerprints}; reference scores (random, expert) = ({record['reference'][0]:.1f}, "
            f"{record['reference'][1]:.1f}).",
            "",
            *task_table(config, source, task, algorithms),
            "",
        ]
        final_logs = config.published.get("adr_final_from_logs", {}).get(task)
        if final_logs is not None:
            lines += [f"The authors' released logs for this task: mean of the last 10 evaluations = {final_logs}.", ""]
    return lines


def planned_runs(config: Config, profile: str, source: str) -> list[tuple[str, str, int]]:
    """(task, algorithm, seed) of every run the profile's default selection plans on ``source`` (what
    ``run_all.py --profile PROFILE --source SOURCE`` would run), in plan order."""
    plan, _, _ = select_plan(config, profile, source=source)
    return [(run.task.name, run.algorithm.name, run.seed) for run in plan.runs]


def planned_data(config: Config, profile: str, source: str) -> dict[str, tuple[str, str, int]]:
    """``{task: (dataset, demonstrations, n_demos)}``: the data each planned task reads now."""
    plan, _, _ = select_plan(config, profile, source=source)
    return {run.task.name: (run.task.dataset, run.task.demonstrations, run.task.n_demos) for run in plan.runs}


def split_superseded(
    config: Config, profile: str, source: str, tasks: dict[str, dict[str, Records]]
) -> tuple[dict[str, dict[str, Records]], list[str]]:
    """(tasks on the data their config names now, names of the others): a task whose runs are all on datasets
    it no longer reads (e.g. ``-v0`` data that was lost and remade as ``-v1``) stays in the tables, but not in
    the findings and aggregates, which must describe the current benchmark."""
    try:
        data = planned_data(config, profile, source)
    except ConfigError:  # a source the profile's task lists do not define: nothing to compare with
        return tasks, []
    superseded = [
        task
        for task, algorithms in tasks.items()
        if task in data and any(_data(r) != data[task] for runs in algorithms.values() for r in runs)
    ]
    return {t: a for t, a in tasks.items() if t not in superseded}, superseded


def _superseded_note(superseded: list[str]) -> list[str]:
    if not superseded:
        return []
    return [
        f"- Not in these statements nor in the aggregates: {', '.join(superseded)}, whose runs so far are on "
        "datasets the task no longer names (see Progress); their rows above are for reference until the runs on "
        "the current data land."
    ]


def _progress(config: Config, profile: str, source: str, tasks: dict[str, dict[str, Records]]) -> list[str]:
    """How much of the profile's plan these records cover, and per task which runs are still missing."""
    try:
        planned = planned_runs(config, profile, source)
    except ConfigError:  # a source the profile's task lists do not define (e.g. a test's own suite)
        return []
    data = planned_data(config, profile, source)
    runs = [(t, a, r) for t, algorithms in tasks.items() for a, runs in algorithms.items() for r in runs]
    done = {(t, a, r["seed"]) for t, a, r in runs if _data(r) == data.get(t, _data(r))}
    elsewhere = sum(_data(r) != data.get(t, _data(r)) for t, _, r in runs)
    missing: dict[str, dict[int, list[str]]] = defaultdict(lambda: defaultdict(list))
    for task, algorithm, seed in planned:
        if (task, algorithm, seed) not in done:
            missing[task][seed].append(algorithm)
    finished = len(planned) - sum(len(a) for seeds in missing.values() for a in seeds.values())
    lines = [f"**Progress**: {finished} of the {len(planned)} runs this profile plans on `{source}` are finished."]
    if elsewhere:
        lines[0] += (
            f" ({elsewhere} runs in the tables below are on other datasets than their task names now and are not "
            "counted: run_all.py runs them again on the new data.)"
        )
    if not missing:
        return [*lines, ""]
    lines[0] += " Still to run:"
    lines.append("")
    for task, seeds in missing.items():
        everything = {a for t, a, _ in planned if t == task}
        by_algorithms: dict[tuple[str, ...], list[int]] = defaultdict(list)
        for seed, algorithms in seeds.items():
            by_algorithms[tuple(algorithms)].append(seed)
        parts = [
            f"seed{'s' if len(group) > 1 else ''} {', '.join(map(str, group))} "
            f"({'every algorithm' if set(algorithms) == everything else ', '.join(algorithms)})"
            for algorithms, group in by_algorithms.items()
        ]
        lines.append(f"- {task}: {'; '.join(parts)}")
    return [*lines, ""]


def _without_oracles(config: Config, tasks: dict[str, dict[str, Records]]) -> dict[str, dict[str, Records]]:
    """The imitation methods only: the oracles (true rewards) are context in the tables, not in the aggregates."""
    return {
        task: {name: runs for name, runs in algorithms.items() if not _is_oracle(config, name)}
        for task, algorithms in tasks.items()
    }


def _names(tasks: dict[str, dict[str, Records]]) -> set[str]:
    return {name for algorithms in tasks.values() for name in algorithms}


def _is_oracle(config: Config, name: str) -> bool:
    """Trained with the true rewards: role ``oracle`` in the config, or (records of another config) an
    ``_oracle`` name."""
    role = config.algorithms[name].role if name in config.algorithms else None
    return role == "oracle" or name.endswith("_oracle")


def _oracle_notes(config: Config, records: Records) -> list[str]:
    """What the oracles in the records are, and which configured oracles have no records here, and why."""
    ran = sorted({r["algorithm"] for r in records if _is_oracle(config, r["algorithm"])})
    lines = []
    if ran:
        names = ", ".join(f"`{name}`" for name in ran)
        lines.append(
            f"- {names}: offline RL with the **true rewards** (d3rlpy 2.8 in its own environment, its reproduction "
            "hyper-parameters, trained on D = D^ u D* with the profile's number of updates), which ADR never sees: "
            "context, left out of the aggregates and the probabilities of improvement."
        )
    profiles = sorted({r["profile"] for r in records if r.get("profile") in config.profiles})
    for name in sorted(n for n in config.algorithms if _is_oracle(config, n) and n not in ran):
        planned = [p for p in profiles if name in config.profiles[p].algorithms]
        if planned:
            why = (
                f"planned by `{'`, `'.join(planned)}` but with no runs yet (run_all.py skips it without `make "
                "oracle-venv`: d3rlpy 2.8 pins gymnasium 1.0.0, so it runs in its own environment)"
            )
        else:
            where = f" (`{'`, `'.join(profiles)}`)" if profiles else ""
            why = (
                f"it is in none of the algorithms of their profiles{where}; run it with `--algorithms {name}` "
                "(docs/getting-started.md, Oracle baselines, gives its cost)"
            )
        lines.append(f"- `{name}`, offline RL with the true rewards, is not in these runs: {why}.")
    return lines


def _aggregate_section(config: Config, tasks: dict, img_dir: Path, stem: str, options: argparse.Namespace) -> list[str]:
    """The aggregate tables and figure of each block of :func:`aggregate_slices` (oracles left out)."""
    imitation = _without_oracles(config, tasks)
    kept, dropped = aggregate_algorithms(imitation)
    imitation = {t: {a: runs for a, runs in algorithms.items() if a in kept} for t, algorithms in imitation.items()}
    slices = aggregate_slices(imitation)
    if not slices:
        return []
    engine_name, engine = interval_engine()
    lines = [
        "### Aggregates over tasks",
        "",
        f"Final scores; 95% CIs from {options.reps} stratified-bootstrap resamples ({engine_name}), which resample "
        "the runs within each task: with one run per task there is no interval (`n/a`). Every algorithm is "
        "aggregated on the same tasks and seeds.",
        "",
    ]
    if dropped:
        names = ", ".join(f"`{display_name(name, config)}`" for name in dropped)
        lines += [f"Left out of the aggregates because they ran on too few of the tasks: {names}.", ""]
    for index, (task_names, seeds) in enumerate(slices):
        path = img_dir / f"aggregate_{stem}{'' if index == 0 else f'__block{index + 1}'}.png"
        lines += _aggregate_block(config, imitation, task_names, seeds, engine, path, options.reps)
    return lines


def _aggregate_block(
    config: Config,
    tasks: dict,
    task_names: list[str],
    seeds: list[int],
    engine: Callable,
    path: Path,
    reps: int,
) -> list[str]:
    matrices = score_matrices(tasks, task_names, seeds)
    matrices = {name: matrices[name] for name in algorithm_order(config, set(matrices))}
    aggregated = aggregates(matrices, reps, engine)
    improved = improvements(matrices, reps, engine, config.adr_algorithms)
    plot_aggregates(config, aggregated, improved, path, len(seeds))
    in_block = len(matrices) * len(task_names) * len(seeds)
    left_out = sum(len(runs) for algorithms in tasks.values() for runs in algorithms.values()) - in_block

    def interval(low: float, high: float, digits: int) -> str:
        return f"[{low:.{digits}f}, {high:.{digits}f}]" if len(seeds) > 1 else "n/a"

    seed_label = f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
    outside = f"; {left_out} other imitation run(s) are not in this block" if left_out else ""
    lines = [
        f"**{len(task_names)} task(s) x {seed_label}** ({', '.join(task_names)}{outside}).",
        "",
        "| algorithm | IQM [95% CI] | mean [95% CI] | runs per task |",
        "|---|---|---|---|",
    ]
    for name, values in aggregated.items():
        iqm, mean = values["iqm"], values["mean"]
        lines.append(
            f"| {display_name(name, config)} | {iqm[0]:.1f} {interval(iqm[1], iqm[2], 1)} | {mean[0]:.1f} "
            f"{interval(mean[1], mean[2], 1)} | {len(seeds)} |"
        )
    if improved:
        lines += ["", "| probability of improvement | P [95% CI] |", "|---|---|"]
        lines += [
            f"| P({x} > {display_name(y, config)}) | {v[0]:.2f} {interval(v[1], v[2], 2)} |" for x, y, v in improved
        ]
    return [*lines, "", f"![aggregates]({path.parent.name}/{path.name})", ""]


def _alias_notes(config: Config, records: Records) -> list[str]:
    ran = {r["algorithm"] for r in records}
    return [
        f"- `{display_name(name, config)}`: one set of runs under several names (`same_as` in algorithms.yaml"
        + (
            '; unweighted regression on D is BC on D, so the "without DWR" ablation is the BC-on-D baseline).'
            if name == "bc_all"
            else ")."
        )
        for name in aliases(config)
        if name in ran
    ]


def commit_summary(records: Records) -> str:
    """The commits the runs were made at, in the order they were first used, with how many runs each (and how many
    of those ran code with uncommitted changes).

    Records without ``git_changed_code`` come from before the check was limited to the code: their ``git_dirty``
    also counted the results file the runs append to, so it is true of nearly every run and is not counted here.
    """
    runs: dict[str, list[bool]] = {}
    unchecked = 0
    for record in sorted(records, key=lambda r: r.get("finished_at", "")):
        checked = "git_changed_code" in record
        unchecked += not checked
        dirty = checked and bool(record["git_changed_code"])
        runs.setdefault(str(record.get("git_commit", "unknown"))[:12], []).append(dirty)
    labels = []
    for commit, dirty in runs.items():
        extra = f", {sum(dirty)} with uncommitted code changes" if any(dirty) else ""
        labels.append(f"{commit} ({len(dirty)}{extra})")
    summary = ", ".join(labels)
    if unchecked:
        runs_predate = "1 run predates" if unchecked == 1 else f"{unchecked} runs predate"
        summary += (
            f" ({runs_predate} the check for uncommitted changes to the code alone: whether their code had any is "
            "not known)"
        )
    return summary


def machine_summary(records: Records) -> str:
    """Which CPUs (and, since 2026-12-17, their numpy / BLAS / torch / libm kernels) and library versions the runs were
    made with (records carry them since 2026-12-16)."""
    cpus: dict[str, int] = defaultdict(int)
    versions: dict[str, int] = defaultdict(int)
    for record in records:
        if "machine" in record:
            where = record["machine"]
            kernels = where.get("kernels") or {}  # recorded since 2026-12-17 (sb3_adr.machine)
            paths = [kernels.get(name) for name in ("numpy_simd", "blas", "torch_cpu", "libm")]
            labels = ("numpy", "BLAS", "torch", "libm")
            kernel_text = "".join(f", {label} {path}" for label, path in zip(labels, paths) if path)
            cpus[f"{where.get('cpu_model')}, {where.get('cpus')} CPUs{kernel_text}"] += 1
        if "versions" in record:
            versions[", ".join(f"{name} {v}" for name, v in record["versions"].items() if v)] += 1
    unknown = sum("machine" not in record for record in records)
    if not cpus:
        return "The runs do not record their machine."
    parts = [f"{cpu} ({n})" for cpu, n in sorted(cpus.items())]
    text = f"Machines of the runs (runs each): {'; '.join(parts)}"
    text += f"; not recorded ({unknown})." if unknown else "."
    if versions:
        text += " Libraries: " + "; ".join(f"{v} ({n})" for v, n in sorted(versions.items())) + "."
    return text


def results_markdown(
    records: Records, config: Config, results_path: Path, out: Path, options, left_out: Records = ()
) -> str:
    """The whole of docs/results.md (``left_out``: records ``split_by_data`` kept out of the tables)."""
    img_dir = out / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    info = machine()
    commands = sorted({r["command"] for r in records if r.get("command")})
    lines = [
        "# Benchmark results",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M %Z')} by `{options.command}` from `{results_path}` "
        f"({len(records)} runs).",
        "",
        f"Machine (of this report): {info['platform']}, {info['processor']}, {info['cpus']} CPUs ({info['nproc']} "
        f"usable, `nproc`), Python {info['python']}. {machine_summary(records)} Commits of the runs (runs each): "
        f"{commit_summary(records)}.",
        "",
        "Commands that produced the runs:",
        "",
        *[f"    {command}" for command in commands],
        "",
        "How to read this:",
        "",
        "- **Final score** (the headline) = mean D4RL-normalised score (x100, with the dataset's reference scores) "
        "of the last evaluations of a run, mean ± sample std (ddof=1) over seeds; `(n=k)` marks a cell with fewer "
        "seeds than the fullest cell of its table. Each evaluation = deterministic episodes (how many: the "
        "Budget line); the learning curves show the mean ± sample std over seeds.",
        f"- **{MAX_LABEL}** = the maximum over all evaluations of a run (what the paper's tables average): an "
        "optimistic number, shown only as a secondary column (docs/index.md, Honesty notes).",
        "- **Paper ADR (published)** = the paper's numbers, measured on D4RL's datasets and envs (it names no "
        "versions) as maxima over training, ± the paper's std over its seeds (a population std, ddof=0, as its "
        "own all-seeds table gives it). Our datasets are not D4RL's (local remakes with the D4RL recipe, or the "
        "embedded / synthetic ones): context, not a like-for-like comparison. Each section's \"The paper's tables\""
        " adds the paper's other methods (ORIL, DemoDICE, CEIL ...; BC and the oracles on Adroit / Kitchen), as "
        "it prints them.",
        *_alias_notes(config, records),
        *_oracle_notes(config, records),
        *left_out_note(list(left_out)),
        "",
    ]
    out_dir = results_path.parent

    def order(key: GroupKey) -> tuple:  # per (profile, source), the current budget's section first
        return key[0], key[1], key[2] != current_budget_id(config, key[0]), key[2]

    for key, tasks in sorted(group_records(records).items(), key=lambda item: order(item[0])):
        lines += _group_section(config, key, tasks, out_dir, img_dir, options)
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description="Write docs/results.md and docs/img/*.png from runs.jsonl.",
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument("--results", default="results/runs.jsonl", help="the runs.jsonl of run_all.py")
    parser.add_argument("--out", default="docs", help="folder for results.md (figures go to OUT/img/)")
    parser.add_argument("--profile", nargs="+", default=None, help="only these profiles")
    parser.add_argument("--source", nargs="+", default=None, help="only these sources")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--tsne-points", type=int, default=1000, help="points per t-SNE panel (all groups)")
    parser.add_argument("--config-dir", default=str(CONFIG_DIR), help="folder of the YAML configs")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    import shlex

    options = build_parser().parse_args(argv)
    options.command = shlex.join(["python", "benchmarks/report.py", *(sys.argv[1:] if argv is None else argv)])
    results_path = Path(options.results)
    records = read_records(results_path)
    if options.profile:
        records = [r for r in records if r["profile"] in options.profile]
    if options.source:
        records = [r for r in records if r.get("source") in options.source]
    config = load_config(options.config_dir)
    records, left_out = split_by_data(records, config)
    records, left_out = latest_records(records), latest_records(left_out)
    if not records:
        print(
            f"report.py: no finished runs in {results_path} (for the selection): run benchmarks/run_all.py first "
            "(it writes <out>/runs.jsonl); this project's own records are results/quick/runs.jsonl and "
            "results/standard/runs.jsonl",
            file=sys.stderr,
        )
        return 1
    out = Path(options.out)
    text = results_markdown(records, config, results_path, out, options, left_out)
    atomic_write_text(out / "results.md", text)
    print(f"wrote {out / 'results.md'} and figures in {out / 'img'}/ from {len(records)} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
