"""Oracle offline RL with the true rewards (IQL, CQL through d3rlpy) for run_all.py, in its own virtual environment.

d3rlpy 2.8 pins ``gymnasium==1.0.0``, which cannot share a virtual environment with this project's gymnasium and
Minari, so this script runs under the oracle environment's python (``make oracle-venv`` makes ``.venv-oracle/``)
and imports nothing from sb3_adr (only ``_bench_io`` beside it, which is standard library only).
``_bench_oracle.py`` (the project's side) writes its inputs, starts it, and turns its output into a runs.jsonl
record; the protocol is the same as every other algorithm's: ``eval_every`` gradient updates, then
``len(episode_seeds[i])`` deterministic episodes reset with the given seeds, scored with the given (random,
expert) reference returns.

Inputs (``--spec SPEC.json``): ``data`` (an ``.npz`` with observations, actions, rewards, terminals, timeouts: the
transitions of D with each episode's last one flagged), ``expert_states`` (an ``.npz`` whose ``observations``
get the policy's actions for the report's Figure-2 analogue), ``algorithm`` (``iql`` or ``cql``),
``hyperparameters``, ``env_id``, ``env_kwargs``, ``max_episode_steps``, ``reference``, ``updates``,
``eval_every``, ``episode_seeds`` (one list per evaluation), ``seed``, ``run_dir``, ``threads``, ``stop_after``
(stop after this many evaluations in this call, for tests of resumption; ``None``: run to the end) and
``evaluate_here`` (default true; false for envs this environment cannot make, gymnasium-robotics' Adroit: then
each evaluation point saves the greedy policy as TorchScript, ``policies/update_<update>.pt``, d3rlpy's
``save_policy``, and the project's process runs the episodes).

Outputs in ``run_dir``: after every evaluation a checkpoint ``step_<update>/`` (``model.d3``: weights, optimisers,
lr schedule and fitted scalers; ``random_states.pkl``: numpy, torch and ``random`` streams) and ``state.json``
(the evaluations so far, wall time, the checkpoint's name), so that a killed run resumes where it stopped and
continues exactly as if it had not been interrupted; at the end, ``actions.npz``.
"""

from __future__ import annotations

import argparse
import json
import pickle
import random
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from _bench_io import atomic_write_text  # standard library only: shared with the project's side

# Keys of `hyperparameters` that this script interprets; every other key goes to d3rlpy's IQLConfig / CQLConfig.
SPECIAL_KEYS = ("hidden_units", "return_based_reward_multiplier", "cosine_actor_lr")


def make_algo(algorithm: str, hyperparameters: dict[str, Any], updates: int):
    """The d3rlpy algorithm with the given settings (d3rlpy's reproduction settings come from algorithms.yaml)."""
    import d3rlpy

    configs = {"iql": d3rlpy.algos.IQLConfig, "cql": d3rlpy.algos.CQLConfig}
    if algorithm not in configs:
        raise ValueError(f"algorithm {algorithm!r} is not supported: choose from {sorted(configs)}.")
    kwargs = {k: v for k, v in hyperparameters.items() if k not in SPECIAL_KEYS}
    if "hidden_units" in hyperparameters:
        encoder = d3rlpy.models.encoders.VectorEncoderFactory(list(hyperparameters["hidden_units"]))
        kwargs["actor_encoder_factory"] = encoder
        kwargs["critic_encoder_factory"] = encoder
        if algorithm == "iql":
            kwargs["value_encoder_factory"] = encoder
    if "return_based_reward_multiplier" in hyperparameters:
        multiplier = float(hyperparameters["return_based_reward_multiplier"])
        kwargs["reward_scaler"] = d3rlpy.preprocessing.ReturnBasedRewardScaler(multiplier=multiplier)
    if hyperparameters.get("cosine_actor_lr"):
        schedule = d3rlpy.optimizers.CosineAnnealingLRFactory(T_max=updates)
        kwargs["actor_optim_factory"] = d3rlpy.optimizers.AdamFactory(lr_scheduler_factory=schedule)
    return configs[algorithm](**kwargs).create(device="cpu:0")


def load_dataset(path: str):
    import d3rlpy

    data = np.load(path)
    return d3rlpy.dataset.MDPDataset(
        observations=data["observations"],
        actions=data["actions"],
        rewards=data["rewards"].reshape(-1, 1),
        terminals=data["terminals"],
        timeouts=data["timeouts"],
        action_space=d3rlpy.ActionSpace.CONTINUOUS,
    )


def evaluate(algo, env, seeds: list[int], reference: list[float]) -> dict[str, float]:
    """Deterministic episodes, normalised score x100 (D4RL's formula), as _bench_worker.evaluate does."""
    returns = []
    for episode_seed in seeds:
        obs, _ = env.reset(seed=int(episode_seed))
        total, done = 0.0, False
        while not done:
            action = algo.predict(np.asarray(obs, dtype=np.float32)[None])[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    low, high = reference
    scores = 100.0 * (np.asarray(returns) - low) / (high - low)
    return {"score": float(scores.mean()), "score_std": float(scores.std()), "return": float(np.mean(returns))}


def export_policy(algo, run_dir: Path, update: int) -> str:
    """The greedy policy as TorchScript (d3rlpy's ``save_policy``; what ``algo.predict`` computes), for an env this
    environment cannot make; its path relative to ``run_dir``. Written to a temporary name, then renamed."""
    folder = run_dir / "policies"
    folder.mkdir(exist_ok=True)
    name = f"update_{update:010d}.pt"
    algo.save_policy(str(folder / f".{name}.tmp.pt"))
    (folder / f".{name}.tmp.pt").replace(folder / name)
    return f"policies/{name}"


def _random_states() -> dict[str, Any]:
    """Every random stream d3rlpy draws from (batches: numpy; sampled actions: torch), for an exact resume."""
    import torch

    return {"numpy": np.random.get_state(), "torch": torch.get_rng_state(), "random": random.getstate()}


def _restore_random_states(states: dict[str, Any]) -> None:
    import torch

    np.random.set_state(states["numpy"])
    torch.set_rng_state(states["torch"])
    random.setstate(states["random"])


def save_checkpoint(algo, state: dict[str, Any], run_dir: Path) -> None:
    """Weights, optimiser, scalers and random streams in a new ``step_<update>/`` folder, then ``state.json`` naming
    it (the commit point: a kill before it leaves the previous checkpoint in force), then the older folders go."""
    update = state["evaluations"][-1]["update"]
    folder = run_dir / f"step_{update:010d}"
    folder.mkdir(exist_ok=True)
    algo.save(str(folder / "model.d3"))
    with open(folder / "random_states.pkl", "wb") as f:
        pickle.dump(_random_states(), f)
    atomic_write_text(run_dir / "state.json", json.dumps({**state, "checkpoint": folder.name}))
    for old in run_dir.glob("step_*"):
        if old.name != folder.name:
            shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(run_dir: Path):
    """The algorithm and state of ``run_dir``'s last checkpoint, random streams restored; ``(None, None)`` if none."""
    import d3rlpy

    state_path = run_dir / "state.json"
    if not state_path.exists():
        return None, None
    state = json.loads(state_path.read_text())
    folder = run_dir / state["checkpoint"]
    algo = d3rlpy.load_learnable(str(folder / "model.d3"), device="cpu:0")
    algo.set_grad_step(state["evaluations"][-1]["update"])  # load_learnable starts the counter at 0
    with open(folder / "random_states.pkl", "rb") as f:
        _restore_random_states(pickle.load(f))
    return algo, state


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate to the end, resuming ``run_dir``'s checkpoint if there is one; return the state."""
    import d3rlpy
    import gymnasium as gym
    import torch

    torch.set_num_threads(int(spec.get("threads", 1)))
    run_dir = Path(spec["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    dataset = load_dataset(spec["data"])
    n_evaluations = int(spec["updates"]) // int(spec["eval_every"])
    algo, state = load_checkpoint(run_dir)
    if algo is None:
        d3rlpy.seed(int(spec["seed"]))
        algo = make_algo(spec["algorithm"], spec["hyperparameters"], int(spec["updates"]))
        state = {"evaluations": [], "wall_s": 0.0, "eval_wall_s": 0.0, "resumed": 0, "d3rlpy": d3rlpy.__version__}
    elif len(state["evaluations"]) < n_evaluations:
        state["resumed"] += 1
    evaluate_here = spec.get("evaluate_here", True)
    if evaluate_here:
        env = gym.make(spec["env_id"], max_episode_steps=spec.get("max_episode_steps"), **spec.get("env_kwargs", {}))
    eval_every, stop_after = int(spec["eval_every"]), spec.get("stop_after")
    first = len(state["evaluations"])
    for evaluation in range(first, n_evaluations):
        if stop_after is not None and evaluation - first >= stop_after:
            print(f"stopping after {stop_after} evaluations as asked; the checkpoint resumes the run", flush=True)
            return state
        start = time.time()
        algo.fit(
            dataset,
            n_steps=eval_every,
            n_steps_per_epoch=eval_every,
            logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
            show_progress=False,
            save_interval=10**9,
        )
        update = (evaluation + 1) * eval_every
        eval_start = time.time()
        if evaluate_here:
            result = evaluate(algo, env, spec["episode_seeds"][evaluation], spec["reference"])
            print(f"update {update}: score {result['score']:.2f}", flush=True)
        else:
            result = {"policy": export_policy(algo, run_dir, update)}
            print(f"update {update}: policy saved to {result['policy']}", flush=True)
        state["evaluations"].append({"update": update, **result})
        state["eval_wall_s"] += time.time() - eval_start
        state["wall_s"] += time.time() - start
        save_checkpoint(algo, state, run_dir)
    if evaluate_here:
        env.close()
    expert_states = np.load(spec["expert_states"])["observations"].astype(np.float32)
    np.savez_compressed(run_dir / "actions.npz", policy_actions=algo.predict(expert_states))
    return state


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", required=True, help="the run's spec JSON (written by _bench_oracle.py)")
    args = parser.parse_args(argv)
    run(json.loads(Path(args.spec).read_text()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
