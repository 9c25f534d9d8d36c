"""The prose of results.md: findings read off the numbers, notes, progress, and the sections that put the tables,
aggregates and figures together."""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from _bench_config import Config, ConfigError
from _bench_io import machine

from .beyond import ANCHORED_CANDIDATES, beyond_section, selected_in_place_of_candidates
from .figures import (
    adr_actions_files_missing,
    plot_action_tsne,
    plot_aggregates,
    plot_curves,
    plot_noise,
    plot_ood_heatmap,
)
from .records import (
    MAX_LABEL,
    GroupKey,
    Records,
    algorithm_order,
    current_budget_id,
    data_of,
    display_name,
    group_records,
    is_oracle,
    left_out_note,
    names_of,
    planned_data,
    planned_runs,
    split_superseded,
    without_oracles,
)
from .stats import INTERVAL_METHOD, aggregate_algorithms, aggregate_slices, aggregates, improvements, score_matrices
from .tables import alias_notes, commit_summary, machine_summary, oracle_notes, overview_table, paper_tables, task_table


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
    oracles = [a for a in algorithm_order(config, names_of(tasks)) if is_oracle(config, a)]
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
    if any(name in ANCHORED_CANDIDATES for name in names_of(on_current_data)):
        lines += beyond_section(without_oracles(config, on_current_data), options.reps, targets=profile == "beyond")
    plot_curves(config, source, tasks, img_dir / f"curves_{stem}.png")
    lines += ["### Learning curves", "", f"![learning curves](img/curves_{stem}.png)", ""]
    if plot_ood_heatmap(config, out_dir, tasks, img_dir / f"ood_{stem}.png"):
        lines += [
            "### Actions on the last states of an expert episode (the paper's OOD comparison)",
            "",
            "The expert's actions on the last states (up to 20) of D*'s best episode, then each algorithm's absolute "
            "error there (its first seed that saved them), one colour scale per task.",
            "",
            f"![OOD heatmap](img/ood_{stem}.png)",
            "",
        ]
    selecting = any(name in ANCHORED_CANDIDATES for name in names_of(on_current_data))
    noisy = selected_in_place_of_candidates(on_current_data) if selecting else tasks
    if plot_noise(config, noisy, img_dir / f"noise_{stem}.png"):
        lines += [
            "### Robustness to noise on the demonstrations' actions",
            "",
            "Final score against w, where D*'s actions are `a + w N(0, 1)` clipped to the bounds (the rows "
            "`task__w<w>` above; w = 0 is the task's own row): mean over seeds, bars ± sample std. Where the "
            "beyond method's candidates ran, `bc_demos_selected` and `anchored_selected` (chosen per row by the "
            "state distance to D*, as in the beyond section) stand for them.",
            "",
            f"![robustness to action noise](img/noise_{stem}.png)",
            "",
        ]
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
    elif adr_actions_files_missing(config, out_dir, tasks):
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
    done = {(t, a, r["seed"]) for t, a, r in runs if data_of(r) == data.get(t, data_of(r))}
    elsewhere = sum(data_of(r) != data.get(t, data_of(r)) for t, _, r in runs)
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


DOMAIN_NAMES = {"gym_mujoco": "Gym-MuJoCo", "adroit": "Adroit", "kitchen": "Kitchen"}


def _aggregate_section(config: Config, tasks: dict, img_dir: Path, stem: str, options: argparse.Namespace) -> list[str]:
    """The aggregate tables and figures (oracles left out), one set per domain of the tasks: the paper keeps its
    Gym-MuJoCo and Adroit / Kitchen tables apart, and scores normalised by different experts do not pool."""
    imitation = without_oracles(config, tasks)
    by_domain: dict[str, dict] = {}
    for task, algorithms in imitation.items():
        domain = next((r.get("domain") for runs in algorithms.values() for r in runs), None) or "unknown"
        by_domain.setdefault(domain, {})[task] = algorithms
    if len(by_domain) <= 1:
        return _domain_aggregates(config, imitation, img_dir, stem, options, "### Aggregates over tasks")
    lines: list[str] = []
    order = list(DOMAIN_NAMES)  # the paper's order; a domain it does not have comes after, by name
    for domain in sorted(by_domain, key=lambda d: (order.index(d) if d in order else len(order), d)):
        heading = f"### Aggregates over the {DOMAIN_NAMES.get(domain, domain)} tasks"
        lines += _domain_aggregates(config, by_domain[domain], img_dir, f"{stem}__{domain}", options, heading)
    return lines


def _domain_aggregates(
    config: Config, imitation: dict, img_dir: Path, stem: str, options: argparse.Namespace, heading: str
) -> list[str]:
    """The aggregate tables and figure of each block of :func:`aggregate_slices` over ``imitation``'s tasks."""
    kept, dropped = aggregate_algorithms(imitation)
    imitation = {t: {a: runs for a, runs in algorithms.items() if a in kept} for t, algorithms in imitation.items()}
    slices = aggregate_slices(imitation)
    if not slices:
        return []
    lines = [
        heading,
        "",
        f"Final scores; 95% CIs from {options.reps} stratified-bootstrap resamples ({INTERVAL_METHOD}), which resample "
        "the runs within each task: with one run per task there is no interval (`n/a`). Every algorithm is "
        "aggregated on the same tasks and seeds.",
        "",
    ]
    if dropped:
        names = ", ".join(f"`{display_name(name, config)}`" for name in dropped)
        lines += [f"Left out of the aggregates because they ran on too few of the tasks: {names}.", ""]
    for index, (task_names, seeds) in enumerate(slices):
        path = img_dir / f"aggregate_{stem}{'' if index == 0 else f'__block{index + 1}'}.png"
        lines += _aggregate_block(config, imitation, task_names, seeds, path, options.reps)
    return lines


def _aggregate_block(
    config: Config,
    tasks: dict,
    task_names: list[str],
    seeds: list[int],
    path: Path,
    reps: int,
) -> list[str]:
    matrices = score_matrices(tasks, task_names, seeds)
    matrices = {name: matrices[name] for name in algorithm_order(config, set(matrices))}
    aggregated = aggregates(matrices, reps)
    improved = improvements(matrices, reps, config.adr_algorithms)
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
        *alias_notes(config, records),
        *oracle_notes(config, records),
        *left_out_note(list(left_out)),
        "",
    ]
    out_dir = results_path.parent

    def order(key: GroupKey) -> tuple:  # per (profile, source), the current budget's section first
        return key[0], key[1], key[2] != current_budget_id(config, key[0]), key[2]

    for key, tasks in sorted(group_records(records).items(), key=lambda item: order(item[0])):
        lines += _group_section(config, key, tasks, out_dir, img_dir, options)
    return "\n".join(lines) + "\n"
