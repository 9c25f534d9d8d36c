"""Oracle baselines: offline RL with the true rewards (IQL / CQL through d3rlpy), for the report's context.

ADR never sees rewards; these do, so they are labelled *oracle* and are not what ADR is compared against.
d3rlpy 2.8 pins ``gymnasium==1.0.0``, so it lives in its own virtual environment (``make oracle-venv`` makes
``.venv-oracle/``; ``SB3_ADR_ORACLE_PYTHON`` points at another python) and runs as a subprocess:
this module writes D (with rewards and episode ends) and the run's spec, starts ``oracle_d3rlpy.py`` there, and
turns its output into the same runs.jsonl record as every other algorithm's (same evaluation seeds, same
reference scores, same final / max protocol). The subprocess checkpoints after every evaluation (weights,
optimisers, scalers and random streams), so a killed oracle run resumes with the numbers of an uninterrupted one.

The oracle environment makes the Gym-MuJoCo envs and evaluates there. It has no gymnasium-robotics (whose
releases that make Adroit's v1 envs need a newer gymnasium than d3rlpy's), so on Adroit the subprocess saves its
greedy policy as TorchScript at every evaluation point and this process runs the episodes, in the env every
other algorithm is evaluated in (success rates included).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from _bench_config import ORACLE_ENV_DOMAINS
from _bench_io import REPO_ROOT, atomic_write_text
from _bench_plan import RunJob

ORACLE_PYTHON_VARIABLE = "SB3_ADR_ORACLE_PYTHON"
DEFAULT_ORACLE_PYTHON = REPO_ROOT / ".venv-oracle" / "bin" / "python"
ORACLE_SCRIPT = Path(__file__).resolve().parent / "oracle_d3rlpy.py"
# Bump when export_transitions writes something different: a run folder's data.npz of another version is remade.
EXPORT_VERSION = 1


def oracle_python() -> Path:
    """The python of the oracle environment: ``$SB3_ADR_ORACLE_PYTHON``, else ``.venv-oracle/bin/python``."""
    return Path(os.environ.get(ORACLE_PYTHON_VARIABLE) or DEFAULT_ORACLE_PYTHON)


def oracle_unavailable() -> str | None:
    """Why the oracle runs cannot start here (``None`` when they can)."""
    python = oracle_python()
    if python.exists():
        return None
    return (
        f"the oracle environment's python {python} does not exist: run `make oracle-venv` (d3rlpy in its own "
        f"virtual environment), or set {ORACLE_PYTHON_VARIABLE} to a python that has d3rlpy"
    )


def export_transitions(dataset, demonstrations, n_demos: int, path: Path) -> int:
    """Write D = D^ u D* (the top ``n_demos`` episodes of ``demonstrations``) with rewards and episode ends.

    The layout is d3rlpy's ``MDPDataset``: one row per transition (an episode's final observation, which has no
    action, is dropped as in D4RL), ``terminals`` set on the last row of an episode that terminated and
    ``timeouts`` on the last row of any other episode. Returns the number of rows.
    """
    from gymnasium import spaces

    from sb3_adr.data import dataset_name, top_k_indices

    parts: list[dict[str, np.ndarray]] = []
    for role, source, top_k in [("dataset", dataset, None), ("demonstrations", demonstrations, n_demos)]:
        if not isinstance(source.observation_space, spaces.Box):
            raise ValueError(
                f"`{role}` ({dataset_name(source)}) has {type(source.observation_space).__name__} observations: "
                "the oracle baselines take Box observations only (the Gym-MuJoCo tasks)."
            )
        episodes = [_episode_rows(episode, source.observation_space) for episode in source.iterate_episodes()]
        if top_k is not None:  # returns summed in float64, as load_transitions ranks them
            returns = np.array([np.sum(rows["rewards"], dtype=np.float64) for rows in episodes])
            episodes = [episodes[i] for i in top_k_indices(returns, top_k)]
        parts += episodes
    arrays = {key: np.concatenate([rows[key] for rows in parts]) for key in parts[0]}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays, fingerprint=np.array(export_fingerprint(dataset, demonstrations, n_demos)))
    os.replace(tmp, path)
    return len(arrays["actions"])


def export_fingerprint(dataset, demonstrations, n_demos: int) -> str:
    """What an export was made from (ids, contents, n_demos, EXPORT_VERSION): a dataset remade under the same id
    changes it, even with the same sizes (HalfCheetah's datasets always hold 1000 episodes of 1000 steps)."""
    from sb3_adr.data import dataset_name
    from sb3_adr.datasets.info import dataset_fingerprint

    sources = [[dataset_name(d), dataset_fingerprint(d)] for d in (dataset, demonstrations)]
    return json.dumps({"export_version": EXPORT_VERSION, "sources": sources, "n_demos": n_demos})


def _export_is_current(path: Path, dataset, demonstrations, n_demos: int) -> bool:
    if not path.exists():
        return False
    with np.load(path) as data:
        found = str(data["fingerprint"]) if "fingerprint" in data.files else None
    return found == export_fingerprint(dataset, demonstrations, n_demos)


def _episode_rows(episode, observation_space) -> dict[str, np.ndarray]:
    """One episode's rows, read as ``load_transitions`` reads them, plus d3rlpy's episode-end flags."""
    from sb3_adr.data import _episode_arrays

    observations, actions, rewards = _episode_arrays(episode, observation_space)
    n = len(actions)
    terminals = np.zeros(n, dtype=np.float32)
    timeouts = np.zeros(n, dtype=np.float32)
    if bool(episode.terminations[-1]):
        terminals[-1] = 1.0
    else:  # truncated, or cut where the dataset ends: either way not a true terminal
        timeouts[-1] = 1.0
    return {
        "observations": observations.astype(np.float32, copy=False),
        "actions": actions,
        "rewards": rewards.astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def run_oracle(
    job: RunJob,
    dataset,
    demonstrations,
    env_spec,
    reference: tuple[float, float],
    episode_seeds: list[list[int]],
    expert_states: np.ndarray,
    log,
    max_evaluations: int | None = None,
    evaluate_policy: Callable[[Any, list[int]], dict[str, float]] | None = None,
) -> tuple[dict[str, Any], np.ndarray] | None:
    """Train and evaluate ``job`` in the oracle environment; its state (evaluations, wall time) and the policy's
    actions on ``expert_states``, or ``None`` when ``max_evaluations`` stopped it early (it resumes next time).

    :param evaluate_policy: ``(policy, episode seeds) -> evaluation``, this process's evaluation of a policy with
        ``predict``; needed where the oracle environment cannot make the task's env (not Gym-MuJoCo)
    """
    reason = oracle_unavailable()
    if reason is not None:
        raise RuntimeError(f"{job.algorithm.name} cannot run: {reason}.")
    folder = Path(job.out_dir) / "checkpoints" / job.key
    folder.mkdir(parents=True, exist_ok=True)
    _check_settings(folder, job)
    data_path = folder / "data.npz"
    if not _export_is_current(data_path, dataset, demonstrations, job.task.n_demos):
        if (folder / "state.json").exists():  # d3rlpy would resume a model trained on the old data
            raise RuntimeError(
                f"{folder} holds a checkpoint trained on other data than {job.task.dataset} / "
                f"{job.task.demonstrations} hold now (remade since): delete that folder to restart the run on the "
                "new data, or use another --out."
            )
        rows = export_transitions(dataset, demonstrations, job.task.n_demos, data_path)
        log.info("wrote D with rewards (%d transitions) to %s", rows, data_path)
    np.savez(folder / "expert_states.npz", observations=expert_states)
    spec = {
        "algorithm": job.algorithm.engine_kwargs["algorithm"],
        "hyperparameters": {k: v for k, v in job.algorithm.engine_kwargs.items() if k != "algorithm"},
        "data": str(data_path),
        "expert_states": str(folder / "expert_states.npz"),
        "env_id": env_spec.id,
        "env_kwargs": dict(env_spec.kwargs),
        "max_episode_steps": env_spec.max_episode_steps,
        "reference": list(reference),
        "updates": job.profile.updates,
        "eval_every": job.profile.eval_every,
        "episode_seeds": episode_seeds,
        "seed": job.seed,
        "run_dir": str(folder),
        "stop_after": max_evaluations,
        "threads": 1,
        "evaluate_here": job.task.domain in ORACLE_ENV_DOMAINS,
    }
    if not spec["evaluate_here"] and evaluate_policy is None:
        raise ValueError(f"{job.task.name} ({job.task.domain}): the oracle environment cannot make its env; pass "
                         "evaluate_policy to evaluate the exported policies here.")  # fmt: skip
    spec_path = folder / "spec.json"
    atomic_write_text(spec_path, json.dumps(spec, indent=1))
    log_path = log.folder / "oracle.log"
    log.info("running %s %s --spec %s (output: %s)", oracle_python(), ORACLE_SCRIPT.name, spec_path, log_path)
    with open(log_path, "a") as out:
        process = subprocess.Popen(
            [str(oracle_python()), str(ORACLE_SCRIPT), "--spec", str(spec_path)], stdout=out, stderr=subprocess.STDOUT
        )
        try:
            returncode = process.wait()
        finally:  # interrupted (Ctrl-C, or run_all's SIGTERM): the child must not go on writing checkpoints
            if process.poll() is None:
                process.kill()
                process.wait()
    if returncode != 0:
        tail = "".join(log_path.read_text(errors="replace").splitlines(keepends=True)[-15:])
        raise RuntimeError(f"the oracle run exited with status {returncode}; last lines of {log_path}:\n{tail}")
    state = json.loads((folder / "state.json").read_text())
    if len(state["evaluations"]) < job.profile.updates // job.profile.eval_every:
        return None
    if not spec["evaluate_here"]:
        state = _evaluate_exported(state, folder, episode_seeds, evaluate_policy, log)
    return state, np.load(folder / "actions.npz")["policy_actions"]


class ExportedPolicy:
    """A policy the oracle environment saved (d3rlpy's ``save_policy``: TorchScript of its greedy action), with
    the ``predict`` the evaluation calls. The file is one this benchmark's own subprocess wrote. torch 2.13 marks
    ``torch.jit.load`` deprecated (a warning, silenced here; TorchScript is what d3rlpy 2.8 exports): should a
    later torch drop it, the Adroit oracle test fails and says so."""

    def __init__(self, path: Path) -> None:
        import warnings

        import torch

        self._torch = torch  # predict runs once per env step: no import there
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*torch.jit.load.*deprecated", category=DeprecationWarning)
            self.module = torch.jit.load(str(path), map_location="cpu")

    def predict(self, observation, deterministic: bool = True):
        with self._torch.no_grad():
            action = self.module(self._torch.as_tensor(np.asarray(observation, dtype=np.float32)[None]))
        return action.numpy()[0], None


def _evaluate_exported(state: dict[str, Any], folder: Path, episode_seeds, evaluate_policy, log) -> dict[str, Any]:
    """Evaluate each exported policy here, once: the results are kept in ``evaluations_here.json`` (by update), so
    a run stopped during this resumes where it stopped."""
    path = folder / "evaluations_here.json"
    done = {int(update): result for update, result in json.loads(path.read_text()).items()} if path.exists() else {}
    evaluations = []
    for index, entry in enumerate(state["evaluations"]):
        update = int(entry["update"])
        if update not in done:
            start = time.time()
            result = evaluate_policy(ExportedPolicy(folder / entry["policy"]), episode_seeds[index])
            done[update] = {**result, "wall_s": time.time() - start}
            atomic_write_text(path, json.dumps(done))
            log.info("update %d: score %.2f (exported policy, evaluated here)", update, result["score"])
        evaluations.append({**entry, **{k: v for k, v in done[update].items() if k != "wall_s"}})
    eval_wall_s = sum(result["wall_s"] for result in done.values())
    return {**state, "evaluations": evaluations, "eval_wall_s": eval_wall_s, "wall_s": state["wall_s"] + eval_wall_s}


def _check_settings(folder: Path, job: RunJob) -> None:
    """Refuse a checkpoint folder written with other settings; mark a new one with this run's settings."""
    marker = folder / "settings_hash"
    if marker.exists() and marker.read_text().strip() != job.settings_hash:
        raise RuntimeError(
            f"{folder} was written with other settings ({marker.read_text().strip()} != {job.settings_hash}): "
            "the profile or task changed since. Delete that folder to restart the run, or use another --out."
        )
    atomic_write_text(marker, job.settings_hash)
