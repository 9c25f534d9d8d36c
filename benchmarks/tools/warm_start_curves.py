"""Offline to online: TD3 from scratch against TD3 whose actor starts as an imitation policy (``sb3_adr.warm_start``).

    python benchmarks/tools/warm_start_curves.py --tasks hopper-medium halfcheetah-medium --seeds 0 2 4 6 \\
        --imitation bc_demos anchored_selected --out results/warm_start/runs.jsonl
    python benchmarks/tools/warm_start_curves.py --plot results/warm_start/runs.jsonl --figure docs/img/warm_start.png

Variants, per (task, seed): ``scratch`` (TD3 as SB3 builds it, with Gaussian exploration noise), and for each
imitation algorithm of ``--imitation`` (names of benchmarks/configs/algorithms.yaml, trained on the task's local
data for ``--imitation-updates`` updates) ``<name>`` (the warm-started actor, an empty replay buffer) and
``<name>+critic`` (the standard remedy for the dip of offline-to-online fine-tuning: the buffer filled with D,
with its rewards, and the critic trained on it, actor frozen, for ``--critic-steps`` before the first env step).
Every ``--eval-every`` env steps (and at step 0, before any online step) ``--eval-episodes`` deterministic episodes
on a separately seeded env; the normalised scores go to one JSON line per run, appended as each run ends (a rerun
skips the runs already there). The dip: the lowest score in the first ``--dip-window`` steps minus the score at 0.

``anchored_selected`` in ``--imitation`` is the package's best candidate on each task: the setting the ``beyond``
report's reward-free selection picks from the runs in ``--selection-records`` (the task's own demonstration
count; a record's ``imitation`` names it). Where the selection kept BC on D* and that BC is in ``--imitation``
already, its runs are not made twice.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the harness: benchmarks/

from _bench_config import load_config, resolve_algorithms  # noqa: E402
from _bench_io import read_records  # noqa: E402
from report.beyond import SELECTED_ANCHORED, chosen_candidates  # noqa: E402


def evaluate(agent, task, env_seed: int, episodes: int) -> float:
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_adr.evaluation import normalized_score, reference_scores

    env = Monitor(gym.make(task.env_id))
    env.reset(seed=env_seed)
    returns, _ = evaluate_policy(agent, env, n_eval_episodes=episodes, return_episode_rewards=True)
    env.close()
    return float(np.mean(normalized_score(returns, task.reference or reference_scores(task.dataset))))


def make_agent(variant: str, imitation: str | None, task, seed: int, args, config):
    """The TD3 agent of one variant: from scratch (``imitation`` None), or warm-started from a freshly trained
    policy of ``imitation`` (an algorithms.yaml name)."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    from sb3_adr import ADR, warm_start

    env = gym.make(task.env_id)
    n_actions = env.action_space.shape[0]
    td3 = dict(seed=seed, action_noise=NormalActionNoise(np.zeros(n_actions), 0.1 * np.ones(n_actions)))
    if imitation is None:
        return TD3("MlpPolicy", env, device="cpu", **td3)
    remedy = variant.partition("+")[2]
    (algorithm,) = resolve_algorithms(config, [imitation])
    model = ADR("MlpPolicy", env, dataset=task.dataset, demonstrations=task.demonstrations, n_demos=task.n_demos,
                objective=algorithm.objective, policy_data=algorithm.policy_data, ade_weight=algorithm.ade_weight,
                density_steps=args.density_steps, seed=seed, device="cpu", **algorithm.model_kwargs)  # fmt: skip
    model.learn(args.imitation_updates)
    filled = remedy == "critic"
    # learning_starts=0: SB3 takes random actions before learning_starts, which would discard the warm start
    return warm_start(model, TD3, env, fill_replay_buffer=filled, critic_pretraining_steps=args.critic_steps * filled,
                      learning_starts=0, buffer_size=2_500_000 if filled else 1_000_000, **td3)  # fmt: skip


def run(variant: str, imitation: str | None, task, seed: int, args, config) -> dict:
    """One learning curve: evaluations at step 0 and every ``eval_every`` env steps."""
    start = time.time()
    agent = make_agent(variant, imitation, task, seed, args, config)
    curve = [(0, evaluate(agent, task, 10_000 + seed, args.eval_episodes))]
    while curve[-1][0] < args.steps:
        agent.learn(args.eval_every, reset_num_timesteps=False)
        curve.append((agent.num_timesteps, evaluate(agent, task, 10_000 + seed, args.eval_episodes)))
    early = [score for step, score in curve if 0 < step <= args.dip_window]
    return {"task": task.name, "variant": variant, "imitation": imitation, "seed": seed, "curve": curve,
            "dip": min(early) - curve[0][1] if early else None, "final_score": curve[-1][1],
            "steps": args.steps, "imitation_updates": args.imitation_updates, "critic_steps": args.critic_steps,
            "wall_s": time.time() - start, "command": " ".join(sys.argv)}  # fmt: skip


def imitation_of(record: dict) -> str | None:
    """The algorithm a record's actor started from (records made before ``imitation`` was kept: the variant's)."""
    return record.get("imitation", None if record["variant"] == "scratch" else record["variant"].partition("+")[0])


def variants_of(task, args, config, selection_records: list[dict]) -> list[tuple[str, str | None]]:
    """``[(variant, imitation algorithm or None)]`` of one task, ``anchored_selected`` resolved."""
    picks = {}
    if SELECTED_ANCHORED in args.imitation:
        picks = chosen_candidates(selection_records, config, args.source, task.n_demos)
        if task.name not in picks:
            raise SystemExit(
                f"warm_start_curves.py: --imitation {SELECTED_ANCHORED}: {args.selection_records} has no complete "
                f"beyond runs of {task.name} with {task.n_demos} demonstrations to select from; run "
                f"`python benchmarks/run_all.py --profile beyond --tasks {task.name}` first, or pass "
                "--selection-records with the runs.jsonl that has them"
            )
    variants = [("scratch", None)]
    for name in args.imitation:
        imitation = picks[task.name] if name == SELECTED_ANCHORED else name
        if name == SELECTED_ANCHORED and imitation in args.imitation:
            print(f"{task.name}: {SELECTED_ANCHORED} is {imitation} (the selection kept it), run under that name")
            continue
        variants += [(f"{name}{remedy}", imitation) for remedy in ("", "+critic")]
    return variants


def plot(path: Path, figure: Path) -> None:
    """Mean learning curve over seeds per (task, variant), with rliable's 95% bootstrap CI of the mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library

    records = read_records(path)
    tasks = sorted({r["task"] for r in records})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.5), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        curves: dict[tuple, list] = {}
        for record in (r for r in records if r["task"] == task):
            curves.setdefault((record["variant"], imitation_of(record)), []).append(record["curve"])
        for (variant, imitation), runs in curves.items():
            length = min(len(curve) for curve in runs)
            steps = [step for step, _ in runs[0][:length]]
            scores = np.array([[score for _, score in curve[:length]] for curve in runs])  # (seeds, evaluations)
            points, intervals = library.get_interval_estimates(
                {variant: scores}, lambda s: np.mean(s, axis=0), reps=2000
            )  # fmt: skip
            shown = variant if imitation in (None, variant.partition("+")[0]) else f"{variant} = {imitation}"
            ax.plot(steps, points[variant], label=f"{shown} ({len(runs)} seeds)")
            ax.fill_between(steps, intervals[variant][0], intervals[variant][1], alpha=0.2)
        ax.set(title=task, xlabel="env steps", ylabel="normalised score")
        ax.legend(fontsize=7)
    fig.tight_layout()
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["hopper-medium", "halfcheetah-medium"])
    parser.add_argument("--source", default="local", help="the task list's source (local datasets by default)")
    parser.add_argument("--suite-file", action="append", default=[], help="an extra task list (tests)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 2, 4, 6])
    parser.add_argument("--imitation", nargs="+", default=["bc_demos"],
                        help=f"algorithms.yaml names, or {SELECTED_ANCHORED} (the beyond pick)")  # fmt: skip
    parser.add_argument("--selection-records", type=Path, default=Path("results/beyond/runs.jsonl"),
                        help=f"the beyond runs {SELECTED_ANCHORED} is selected from")  # fmt: skip
    parser.add_argument("--imitation-updates", type=int, help="default: the beyond profile's, the selection's budget")
    parser.add_argument("--density-steps", type=int, help="for the algorithms that need them; default: beyond's")
    parser.add_argument("--critic-steps", type=int, default=10_000, help="critic updates of the +critic variant")
    parser.add_argument("--steps", type=int, default=100_000, help="online env steps")
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--dip-window", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=Path("results/warm_start/runs.jsonl"))
    parser.add_argument("--plot", type=Path, help="draw the curves of this runs.jsonl instead of running")
    parser.add_argument("--figure", type=Path, default=Path("docs/img/warm_start.png"))
    args = parser.parse_args(argv)
    if args.plot:
        plot(args.plot, args.figure)
        return 0
    config = load_config(extra_suites=args.suite_file)
    beyond = config.profiles["beyond"].budget()  # the budget anchored_selected was selected at
    args.imitation_updates = args.imitation_updates or beyond["updates"]
    args.density_steps = args.density_steps or beyond["density_steps"]
    settings = (args.steps, args.imitation_updates, args.critic_steps)  # a run made with other settings is redone
    done = {(r["task"], r["variant"], imitation_of(r), r["seed"]) for r in read_records(args.out)
            if (r["steps"], r["imitation_updates"], r["critic_steps"]) == settings}  # fmt: skip
    selection_records = read_records(args.selection_records) if SELECTED_ANCHORED in args.imitation else []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for name in args.tasks:
        task = config.tasks[(name, args.source)]
        variants = variants_of(task, args, config, selection_records)
        for seed in args.seeds:
            for variant, imitation in variants:
                if (name, variant, imitation, seed) in done:
                    continue
                record = run(variant, imitation, task, seed, args, config)
                with args.out.open("a") as file:
                    file.write(json.dumps(record) + "\n")
                print(f"{name} {variant} seed {seed}: final {record['final_score']:.1f} dip {record['dip']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
