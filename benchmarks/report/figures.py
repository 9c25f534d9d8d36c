"""The report's figures: learning curves, aggregates with their CIs, and the t-SNE of actions on expert states."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from _bench_config import Config

from .records import Records, algorithm_order, display_name, published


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


def noise_levels(tasks: dict[str, dict[str, Records]]) -> dict[str, dict[float, str]]:
    """``{task: {w: row}}`` for the tasks run with noise on D*'s actions (rows ``task__w<w>``; ``task`` is w = 0)."""
    levels: dict[str, dict[float, str]] = {}
    for row in tasks:
        base, _, noise = row.partition("__w")
        if noise:
            levels.setdefault(base, {0.0: base} if base in tasks else {})[float(noise)] = row
    return {base: dict(sorted(rows.items())) for base, rows in levels.items()}


def plot_noise(config: Config, tasks: dict[str, dict[str, Records]], path: Path) -> bool:
    """Final score against the noise w on D*'s actions, per task: mean over seeds, bars = ± sample std. False (and
    nothing drawn) without noisy runs."""
    levels = noise_levels(tasks)
    if not levels:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, len(levels), figsize=(4.5 * len(levels), 3.4), squeeze=False)
    for ax, (base, rows) in zip(axes.flat, sorted(levels.items())):
        names = algorithm_order(config, {name for row in rows.values() for name in tasks[row]})
        for name in names:
            points = [(w, [r["final_score"] for r in tasks[row].get(name, [])]) for w, row in rows.items()]
            points = [(w, scores) for w, scores in points if scores]
            stds = [np.std(scores, ddof=1) if len(scores) > 1 else 0.0 for _, scores in points]
            means = [np.mean(scores) for _, scores in points]
            ax.errorbar([w for w, _ in points], means, yerr=stds, label=display_name(name, config), capsize=3)
        ax.set(title=base, xlabel="w (noise on D*'s actions: a + w N(0, 1))", ylabel="final normalised score")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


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


def _tail_actions(out_dir: Path, records: Records) -> tuple[np.ndarray, np.ndarray] | None:
    """(expert, policy) actions on the last states of D*'s best episode, from the first run that saved them."""
    for record in sorted(records, key=lambda r: r.get("seed", 0)):  # the lowest seed, whatever the finishing order
        actions = _actions(out_dir, record)
        if actions is not None and "tail_policy_actions" in actions.files:
            return actions["tail_expert_actions"], actions["tail_policy_actions"]
    return None


def plot_ood_heatmap(config: Config, out_dir: Path, tasks: dict[str, dict[str, Records]], path: Path) -> bool:
    """The paper's OOD comparison (:func:`ood_heatmap_figure`) written to ``path``. False (nothing drawn) where no
    run saved those actions."""
    fig = ood_heatmap_figure(config, out_dir, tasks)
    if fig is None:
        return False
    fig.savefig(path, dpi=100, bbox_inches="tight")
    _plt().close(fig)
    return True


def ood_heatmap_figure(config: Config, out_dir: Path, tasks: dict[str, dict[str, Records]]) -> Any:
    """The paper's OOD comparison: per task (a row) the expert's actions on the last states of D*'s best episode,
    then ``|pi(s) - a*|`` of each algorithm there (its lowest seed whose actions file holds them), one colour scale
    per row (the expert's: -1 to 1, the Gym-MuJoCo and Adroit action bounds). ``None`` where no run saved those
    actions."""
    rows = []
    for task, algorithms in tasks.items():
        found = {
            name: tail
            for name in algorithm_order(config, set(algorithms))
            if (tail := _tail_actions(out_dir, algorithms[name]))
        }
        if found:
            rows.append((task, found))
    if not rows:
        return None
    plt = _plt()
    columns = 1 + max(len(found) for _, found in rows)
    # constrained layout: a row's two-line titles would otherwise sit on the x labels of the row above
    fig, axes = plt.subplots(
        len(rows), columns, figsize=(2.6 * columns, 2.8 * len(rows)), squeeze=False, layout="constrained"
    )
    for ax_row, (task, found) in zip(axes, rows):
        expert = next(iter(found.values()))[0]
        ax_row[0].imshow(expert.T, aspect="auto", cmap="coolwarm", vmin=-1, vmax=1)
        ax_row[0].set_title(f"{task}\nexpert a*", fontsize=8)
        ax_row[0].set(xlabel="last states", ylabel="action dim")
        errors = {name: np.abs(policy - expert) for name, (expert, policy) in found.items()}
        top = max(float(e.max()) for e in errors.values()) or 1.0
        for ax, (name, error) in zip(ax_row[1:], errors.items()):
            image = ax.imshow(error.T, aspect="auto", cmap="magma", vmin=0, vmax=top)
            ax.set_title(f"|pi - a*|\n{display_name(name, config)[:28]}", fontsize=8)
            ax.set(xlabel="last states")
        for ax in ax_row[: 1 + len(errors)]:
            ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))  # action dimensions, not a continuous axis
        fig.colorbar(image, ax=list(ax_row[1:]), fraction=0.02)
        for ax in ax_row[1 + len(errors) :]:
            ax.axis("off")
    return fig


def adr_actions_files_missing(config: Config, out_dir: Path, tasks: dict[str, dict[str, Records]]) -> bool:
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
