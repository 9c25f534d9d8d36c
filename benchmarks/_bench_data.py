"""What both passes share: a task's data and evaluation env, its reference scores, a new ADR model for a job, the
per-job log, and the evaluation protocol (deterministic episodes on reproducible reset seeds)."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from _bench_config import Task
from _bench_plan import DensityJob, RunJob


class RunLog:
    """A per-job log file (``<out>/logs/<key>/run.log``) that also receives Python warnings."""

    def __init__(self, out_dir: str, key: str) -> None:
        self.folder = Path(out_dir) / "logs" / key
        self.folder.mkdir(parents=True, exist_ok=True)
        self.logger = logging.getLogger(f"sb3_adr_bench.{key}")
        self.logger.setLevel(logging.INFO)
        self.logger.propagate = False
        self.handler = logging.FileHandler(self.folder / "run.log")
        self.handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        self.logger.addHandler(self.handler)
        self._showwarning = warnings.showwarning
        warnings.showwarning = self._warning

    def _warning(self, message, category, filename, lineno, file=None, line=None) -> None:
        self.logger.info("%s: %s (%s:%s)", category.__name__, message, filename, lineno)

    def info(self, message: str, *args: Any) -> None:
        self.logger.info(message, *args)

    def sb3_logger(self, name: str):
        """An SB3 logger writing ``<name>.csv`` and ``<name>.txt`` (one pair per training segment, never truncated)."""
        from stable_baselines3.common.logger import CSVOutputFormat, HumanOutputFormat, Logger

        stem = str(self.folder / name)
        return Logger(str(self.folder), [CSVOutputFormat(f"{stem}.csv"), HumanOutputFormat(f"{stem}.txt")])

    def close(self) -> None:
        warnings.showwarning = self._showwarning
        self.logger.removeHandler(self.handler)
        self.handler.close()


# ------------------------------------------------------------------------------------------------ data and envs
def datasets(task: Task):
    """D^ and the demonstrations dataset; downloads only for ``--source minari``."""
    from sb3_adr.data import resolve_dataset

    download = task.source == "minari"
    return resolve_dataset(task.dataset, "dataset", download), resolve_dataset(
        task.demonstrations, "demonstrations", download
    )


def resolve(task: Task):
    """D^, the demonstrations dataset and the evaluation env; downloads only for ``--source minari``."""
    from sb3_adr.data import recover_env
    from sb3_adr.envs import make_env, register_robotics_envs

    dataset, demonstrations = datasets(task)
    if task.env_id.startswith(("Adroit", "FrankaKitchen")):
        register_robotics_envs()
    try:
        env = recover_env(dataset)
    except ValueError:
        env = make_env(task.env_id)
    return dataset, demonstrations, env


def fingerprints(dataset, demonstrations) -> dict[str, str]:
    """What data a run saw, by content (``dataset_fingerprint``): a dataset remade under the same id reads as
    other data in the records, and report.py flags a task whose runs saw different data."""
    from sb3_adr.datasets.info import dataset_fingerprint

    return {
        "dataset_fingerprint": dataset_fingerprint(dataset),
        "demonstrations_fingerprint": dataset_fingerprint(demonstrations),
    }


def task_reference(task: Task, dataset) -> tuple[float, float]:
    from sb3_adr.evaluation import reference_scores

    return task.reference if task.reference is not None else reference_scores(dataset)


def new_model(job: RunJob | DensityJob, dataset, demonstrations, env, objective: str, policy_data: str):
    from sb3_adr import ADR

    profile = job.profile
    density_from = None
    if isinstance(job, RunJob) and job.density is not None:
        density_from = str(job.density.path)
    return ADR(
        "MlpPolicy",
        env,
        dataset=dataset,
        demonstrations=demonstrations,
        n_demos=job.task.n_demos,
        learning_rate=profile.learning_rate,
        batch_size=profile.batch_size,
        objective=objective,
        density_estimator=profile.density_estimator,
        density_steps=profile.density_steps,
        density_learning_rate=profile.density_learning_rate,
        density_batch_size=profile.density_batch_size,
        density_kwargs=dict(profile.density_kwargs),
        ade_weight=job.ade_weight if isinstance(job, DensityJob) else job.algorithm.ade_weight,
        n_importance_samples=profile.n_importance_samples,
        density_from=density_from,
        policy_data=policy_data,
        density_log_interval=max(1, min(profile.log_interval, profile.density_steps)),
        download=job.task.source == "minari",
        seed=job.seed,
        device="cpu",
        **(job.model_kwargs if isinstance(job, DensityJob) else job.algorithm.model_kwargs),
        **noise_kwargs(job.task),
    )


def noise_kwargs(task: Task) -> dict[str, float]:
    """``demonstrations_action_noise`` for ADR where the run's task has some (none: runs that predate it)."""
    return {"demonstrations_action_noise": task.demonstrations_action_noise} if task.demonstrations_action_noise else {}


# ------------------------------------------------------------------------------------------------ evaluation
def episode_seeds(seed: int, evaluation: int, n_episodes: int) -> list[int]:
    """Different, reproducible reset seeds for every evaluation (so a resumed run sees the same episodes)."""
    state = np.random.SeedSequence([seed, evaluation]).generate_state(n_episodes)
    return [int(s) for s in state]


def selection_seeds(seed: int, evaluation: int, n_episodes: int) -> list[int]:
    """The reset seeds of an evaluation's checkpoint-selection episodes: a stream apart from
    :func:`episode_seeds` (whose ``[seed, evaluation]`` is ``[seed, evaluation, 0]``: no other stream may use 0),
    so that the policy a selection keeps is scored on episodes the selection did not see."""
    state = np.random.SeedSequence([seed, evaluation, 1]).generate_state(n_episodes)
    return [int(s) for s in state]


def evaluate(
    model, env, task: Task, reference: tuple[float, float], seeds: list[int], states: list | None = None
) -> dict[str, float]:
    """Deterministic episodes: normalised score (x100), raw return and, for Adroit, the success rate; the states
    the policy visits are appended to ``states`` when it is given."""
    from sb3_adr.evaluation import normalized_score

    returns, successes = [], []
    for episode_seed in seeds:
        obs, _ = env.reset(seed=episode_seed)
        total, succeeded, done = 0.0, False, False
        while not done:
            if states is not None:
                states.append(obs)
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            succeeded = succeeded or bool(info.get("success", False))
            done = terminated or truncated
        returns.append(total)
        successes.append(succeeded)
    scores = normalized_score(returns, reference)
    result = {"score": float(scores.mean()), "score_std": float(scores.std()), "return": float(np.mean(returns))}
    if task.success_rate:
        result["success_rate"] = float(np.mean(successes))
    return result


def demo_states(demonstrations, n_demos: int) -> np.ndarray:
    """The observations of D* (the top ``n_demos`` episodes the run trains on), for the state distance."""
    from sb3_adr.data import load_transitions

    return np.asarray(load_transitions(demonstrations, "demonstrations", top_k=n_demos).observations)


def state_distance(states: list, demo_states: np.ndarray) -> dict[str, float]:
    """``{"state_distance": d}`` of an evaluation's rollout states to D*'s (``sb3_adr.selection``'s, no reward
    read), or nothing for states that are not flat arrays (Kitchen's dict observations)."""
    from sb3_adr import selection

    if not states or not isinstance(states[0], np.ndarray):
        return {}
    return {"state_distance": float(selection.rollout_state_distance(np.stack(states), demo_states))}
