"""Pass 2 of a benchmark, what a worker does: train and evaluate one run (or a seed group), resumably.

A run trains in chunks of ``eval_every`` policy updates (``ADR.learn(..., reset_num_timesteps=False)``); after
each chunk it evaluates ``eval_episodes`` episodes and writes a checkpoint (the model, the torch RNG state, the
density weights W, the evaluations so far and, with checkpoint selection, the policy it keeps). A killed run
resumes from its last checkpoint and continues exactly as if it had not been interrupted: the RNG state and W are
restored, so the numbers are the same.
Workers run one torch thread each; their output goes to ``<out>/logs/<key>/``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from _bench_data import (
    RunLog,
    episode_seeds,
    evaluate,
    fingerprints,
    new_model,
    noise_kwargs,
    resolve,
    selection_seeds,
    state_distance,
    task_reference,
)
from _bench_data import demo_states as load_demo_states
from _bench_density import load_weights
from _bench_io import code_version, latest_checkpoint, library_versions, machine, write_checkpoint
from _bench_plan import RunGroup, RunJob

LOADED_CODE = code_version()  # (commit, uncommitted code files) of the code this process runs: see code_version
ACTION_SAMPLE_SIZE = 1000  # expert states kept per run for report.py's Figure-2 analogue
TAIL_STATES = 20  # the last states of D*'s best episode, for the paper's OOD heatmap
SELECTED_POLICY = "selected_policy"  # the state's entry (in tensors.pt, not state.json) of the policy kept so far


def execute_runs(unit: RunJob | RunGroup) -> list[dict[str, Any]]:
    """Pass 2's worker (process pool, Ray, or inline): train a run, or a seed group together, and return the
    records (the driver appends them to runs.jsonl). One torch thread: the pool, not torch, parallelises."""
    import torch

    torch.set_num_threads(1)
    if isinstance(unit, RunGroup):
        return train_group(unit)
    return [train_run(unit)]


# ------------------------------------------------------------------------------------------------ checkpoints
def _save_checkpoint(job: RunJob, model, state: dict[str, Any]) -> None:
    import torch

    def write(folder: Path) -> None:
        model.save(folder / "model.zip")
        # the global torch RNG (the model file keeps ADR's own batch / latent-sample generator): with it a resumed
        # run draws what an uninterrupted one does
        tensors: dict[str, Any] = {"rng": torch.get_rng_state()}
        if model.density_weights is not None:
            tensors["density_weights"] = model.density_weights.cpu()
        if SELECTED_POLICY in state:
            tensors[SELECTED_POLICY] = state[SELECTED_POLICY]
        torch.save(tensors, folder / "tensors.pt")
        (folder / "state.json").write_text(json.dumps({k: v for k, v in state.items() if k != SELECTED_POLICY}))

    write_checkpoint(_checkpoint_dir(job), model.num_timesteps, write)


def _checkpoint_dir(job: RunJob) -> Path:
    return Path(job.out_dir) / "checkpoints" / job.key


def _load_checkpoint(job: RunJob, env, log: RunLog):
    """The model and state of the last checkpoint, or ``(None, None)``; a checkpoint of other settings is refused."""
    import torch

    from sb3_adr import ADR

    folder = latest_checkpoint(_checkpoint_dir(job))
    if folder is None:
        return None, None
    state = json.loads((folder / "state.json").read_text())
    if state.get("settings_hash") != job.settings_hash:
        raise RuntimeError(
            f"{folder} was written with other settings ({state.get('settings_hash')} != {job.settings_hash}): "
            "the profile or task changed since. Delete that folder to restart the run, or use another --out."
        )
    model = ADR.load(folder / "model.zip", env=env, device="cpu")
    tensors = torch.load(folder / "tensors.pt", weights_only=True)
    if "density_weights" in tensors:
        model.density_weights = tensors["density_weights"]
    if SELECTED_POLICY in tensors:
        state[SELECTED_POLICY] = tensors[SELECTED_POLICY]
    torch.set_rng_state(tensors["rng"])
    log.info("resumed from %s (%d updates, %d evaluations)", folder, model.num_timesteps, len(state["evaluations"]))
    return model, state


# ------------------------------------------------------------------------------------------------ a run
def train_run(job: RunJob, max_evaluations: int | None = None) -> dict[str, Any] | None:
    """Train and evaluate one run to its end (resuming a checkpoint if there is one) and return its record.

    :param job: the run
    :param max_evaluations: stop after this many evaluations in this call and return ``None`` (the run stays
        unfinished and resumes from its checkpoint next time); used to test resumption, and to time-slice
    """
    log = RunLog(job.out_dir, job.key)
    try:
        if job.algorithm.engine == "d3rlpy":
            return _train_oracle_run(job, log, max_evaluations)
        return _train_run(job, log, max_evaluations)
    finally:
        log.close()


def _start_or_resume(job: RunJob, dataset, demonstrations, env, log: RunLog):
    """The run's model and state: from its last checkpoint, or new; with a fresh SB3 logger for this segment.

    The state records the fingerprints of the data (``state["data"]``): a checkpoint made on other data under the
    same ids (a dataset remade since) is refused rather than trained on further.
    """
    data = fingerprints(dataset, demonstrations)
    model, state = _load_checkpoint(job, env, log)
    if model is None:
        _set_aside_earlier_outputs(job, log)
        model = new_model(job, dataset, demonstrations, env, job.algorithm.objective, job.algorithm.policy_data)
        load_weights(job, model, log)
        state = {"settings_hash": job.settings_hash, "evaluations": [], "wall_s": 0.0, "eval_wall_s": 0.0, "resumed": 0}
    else:
        if state.get("data", data) != data:
            raise RuntimeError(
                f"{_checkpoint_dir(job)} was trained on other data ({state['data']}) than {job.task.dataset} / "
                f"{job.task.demonstrations} hold now ({data}): a dataset was remade under the same id. Remake "
                "the data it was trained on, or delete that folder to restart the run, or use another --out."
            )
        state["resumed"] += 1
    state["data"] = data
    # One SB3 logger per training segment (a resumed run starts a new pair of files; none is overwritten).
    model.set_logger(log.sb3_logger(f"progress_{model.num_timesteps:010d}"))
    return model, state


def _set_aside_earlier_outputs(job: RunJob, log: RunLog) -> None:
    """A run starting afresh whose key ran before (its task now reads other datasets): keep the earlier run's
    action sample and SB3 progress files, renamed ``.earlier-<time>``, rather than overwrite them."""
    stamp = time.strftime("%Y%m%dT%H%M%S")
    earlier = [Path(job.out_dir) / "actions" / f"{job.key}.npz"]
    earlier += (Path(job.out_dir) / "logs" / job.key).glob("progress_0000000000.*")
    for path in earlier:
        if path.exists():
            path.rename(path.with_name(f"{path.name}.earlier-{stamp}"))
            log.info("kept %s of an earlier run as %s.earlier-%s", path.name, path.name, stamp)


def _train_run(job: RunJob, log: RunLog, max_evaluations: int | None) -> dict[str, Any] | None:
    profile, task = job.profile, job.task
    dataset, demonstrations, env = resolve(task)
    reference = task_reference(task, dataset)
    model, state = _start_or_resume(job, dataset, demonstrations, env, log)
    demo_states = load_demo_states(demonstrations, task.n_demos)
    state_start = len(state["evaluations"])
    try:
        for evaluation in range(state_start, profile.updates // profile.eval_every):
            if max_evaluations is not None and evaluation - state_start >= max_evaluations:
                log.info("stopping after %d evaluations as asked; the checkpoint resumes the run", max_evaluations)
                return None
            _train_chunk(job, model, state, env, reference, log, demo_states)
    finally:
        model.logger.close()
        env.close()
    return _finished_record(job, model, state, reference, demonstrations, log)


def _train_oracle_run(job: RunJob, log: RunLog, max_evaluations: int | None) -> dict[str, Any] | None:
    """An oracle baseline (d3rlpy, true rewards) in its own virtual environment: same seeds, same record."""
    from _bench_oracle import run_oracle

    dataset, demonstrations, env = resolve(job.task)
    data = fingerprints(dataset, demonstrations)
    _set_aside_earlier_outputs(job, log)  # (an unfinished oracle run has no action sample yet: only a finished one)
    reference = task_reference(job.task, dataset)
    n_evaluations = job.profile.updates // job.profile.eval_every
    seeds = [episode_seeds(job.seed, i, job.profile.eval_episodes) for i in range(n_evaluations)]
    expert_states, expert_actions, n_sample = _expert_sample(demonstrations, job.task.n_demos)
    try:  # the oracle environment makes its own env from the spec where it can (Gym-MuJoCo), else this one serves
        result = run_oracle(
            job, dataset, demonstrations, env.spec, reference, seeds, expert_states, log, max_evaluations,
            evaluate_policy=lambda policy, its_seeds: evaluate(policy, env, job.task, reference, its_seeds),
        )  # fmt: skip
    finally:
        env.close()
    if result is None:
        log.info("stopping after %d evaluations as asked; the checkpoint resumes the run", max_evaluations)
        return None
    state, policy_actions = result
    state["settings_hash"] = job.settings_hash
    sample = _save_action_sample(expert_actions, policy_actions, n_sample, job)
    record = {**_record(job, state, reference, sample, data), "engine": "d3rlpy", "d3rlpy_version": state.get("d3rlpy")}
    log.info("finished: final %.2f, max %.2f", record["final_score"], record["max_score"])
    return record


def _train_chunk(job: RunJob, model, state: dict[str, Any], env, reference, log: RunLog, demo_states) -> None:
    """``eval_every`` updates, one evaluation, one checkpoint."""
    profile = job.profile
    start = time.time()
    model.learn(profile.eval_every, reset_num_timesteps=model.num_timesteps == 0, log_interval=profile.log_interval)
    _evaluate_and_checkpoint(job, model, state, env, reference, log, time.time() - start, demo_states)


def _evaluate_and_checkpoint(
    job: RunJob, model, state, env, reference, log: RunLog, train_wall_s: float, demo_states: np.ndarray
) -> None:
    eval_start = time.time()
    seeds = episode_seeds(job.seed, len(state["evaluations"]), job.profile.eval_episodes)
    states: list = []
    result = evaluate(model, env, job.task, reference, seeds, states)
    result.update(state_distance(states, demo_states))
    eval_wall_s = time.time() - eval_start
    state["evaluations"].append({"update": model.num_timesteps, **result})
    if job.profile.selection_episodes:
        _select_checkpoint(job, model, state, env, reference, demo_states)
    state["wall_s"] += train_wall_s + eval_wall_s
    state["eval_wall_s"] += eval_wall_s
    log.info("update %d: score %.2f +- %.2f", model.num_timesteps, result["score"], result["score_std"])
    _save_checkpoint(job, model, state)


def _select_checkpoint(job: RunJob, model, state, env, reference, demo_states: np.ndarray) -> None:
    """Checkpoint selection (``Profile.selection_episodes``), after each evaluation: the selection episodes' state
    distance to D* (no return is read), the policy kept where it is the smallest so far (ties keep the earlier);
    after the last evaluation :func:`_score_kept_policy`. A selection over part of a run is another one, so a run
    begun without it, or resumed with another number of selection episodes, gets none (its record no
    ``checkpoint_selection``). Its time goes to ``selection_wall_s``, not to ``wall_s``, which stays comparable."""
    profile, evaluation = job.profile, state["evaluations"][-1]
    kept = state.get("checkpoint_selection")
    if "state_distance" not in evaluation:
        return  # states the distance cannot read (Kitchen's dict observations): no selection
    if any("selection_distance" not in earlier for earlier in state["evaluations"][:-1]):
        return
    if kept is not None and kept["selection_episodes"] != profile.selection_episodes:
        return
    start = time.time()
    states: list = []
    seeds = selection_seeds(job.seed, len(state["evaluations"]) - 1, profile.selection_episodes)
    evaluate(model, env, job.task, reference, seeds, states)  # its return is dropped: only the states count
    distance = state_distance(states, demo_states)["state_distance"]
    evaluation["selection_distance"] = distance
    if kept is None or distance < kept["selection_distance"]:
        state[SELECTED_POLICY] = _policy_copy(model)
        state["checkpoint_selection"] = {"update": evaluation["update"], "selection_distance": distance,
                                         "selection_episodes": profile.selection_episodes}  # fmt: skip
    if len(state["evaluations"]) == profile.updates // profile.eval_every:
        _score_kept_policy(job, model, state, env, reference)
    state["selection_wall_s"] = state.get("selection_wall_s", 0.0) + time.time() - start


def _policy_copy(model) -> dict[str, Any]:
    """A copy of ``model``'s policy parameters that later updates leave alone (``state_dict`` shares storage)."""
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def _score_kept_policy(job: RunJob, model, state, env, reference) -> None:
    """The kept policy's score on ``eval_episodes`` episodes that no evaluation or selection used (the index after
    the last evaluation's), and the last policy's on the same episodes (``last_policy_score``: a paired view)."""
    fresh = episode_seeds(job.seed, len(state["evaluations"]), job.profile.eval_episodes)
    last = evaluate(model, env, job.task, reference, fresh)
    current = _policy_copy(model)
    try:
        model.policy.load_state_dict(state[SELECTED_POLICY])
        scored = evaluate(model, env, job.task, reference, fresh)
    finally:
        model.policy.load_state_dict(current)
    state["checkpoint_selection"].update(scored, last_policy_score=last["score"])


# ------------------------------------------------------------------------------------------------ seeds stacked
def train_group(group: RunGroup) -> list[dict[str, Any]]:
    """The runs of ``group`` trained together (``sb3_adr.learn_stacked``), each evaluated, checkpointed and
    recorded as if it had run alone; each run's ``wall_s`` counts its share of the stacked training time.

    Runs resumed at different points are brought level: each chunk trains the runs with the fewest
    evaluations (all of them, after a kill that hit them together).
    """
    logs = [RunLog(run.out_dir, run.key) for run in group.runs]
    try:
        return _train_group(group, logs)
    finally:
        for log in reversed(logs):  # each restores the warnings hook it replaced: undo them last-in, first-out
            log.close()


def _train_group(group: RunGroup, logs: list[RunLog]) -> list[dict[str, Any]]:
    from sb3_adr import learn_stacked

    runs = list(group.runs)
    profile, task = runs[0].profile, runs[0].task
    dataset, demonstrations, env = resolve(task)
    reference = task_reference(task, dataset)
    started = [_start_or_resume(run, dataset, demonstrations, env, log) for run, log in zip(runs, logs)]
    models, states = [m for m, _ in started], [s for _, s in started]
    demo_states = load_demo_states(demonstrations, task.n_demos)
    n_evaluations = profile.updates // profile.eval_every
    seeds = [run.seed for run in runs]
    try:
        while True:
            counts = [len(state["evaluations"]) for state in states]
            if min(counts) >= n_evaluations:
                break
            behind = [i for i, count in enumerate(counts) if count == min(counts)]
            start = time.time()
            chunk = [models[i] for i in behind]
            reset = chunk[0].num_timesteps == 0
            learn_stacked(chunk, profile.eval_every, log_interval=profile.log_interval, reset_num_timesteps=reset)
            share = (time.time() - start) / len(behind)
            for i in behind:
                logs[i].info("trained stacked with seeds %s", [seeds[j] for j in behind])
                _evaluate_and_checkpoint(runs[i], models[i], states[i], env, reference, logs[i], share, demo_states)
    finally:
        for model in models:
            model.logger.close()
        env.close()
    return [
        _finished_record(run, model, state, reference, demonstrations, log, stacked_seeds=seeds)
        for run, model, state, log in zip(runs, models, states, logs)
    ]


def _finished_record(job: RunJob, model, state, reference, demonstrations, log: RunLog, **extra) -> dict[str, Any]:
    """The record of a finished ADR run: its evaluations, the action sample of its policy, its weight statistics."""
    states, expert_actions, n_sample = _expert_sample(demonstrations, job.task.n_demos)
    policy_actions = model.predict(states, deterministic=True)[0]
    sample = _save_action_sample(expert_actions, policy_actions, n_sample, job)
    record = {**_record(job, state, reference, sample, state["data"]), **extra}
    record["weight_statistics"] = model.weight_statistics()
    log.info("finished: final %.2f, max %.2f", record["final_score"], record["max_score"])
    return record


def _expert_sample(demonstrations, n_demos: int) -> tuple[np.ndarray, np.ndarray, int]:
    """States of D* and the expert's actions there, the same for every algorithm of a task: (up to) 1000 at
    random (the t-SNE), then the last ``TAIL_STATES`` of D*'s best episode (the paper's OOD heatmap); and the
    number of the random ones."""
    from sb3_adr.data import load_transitions

    expert = load_transitions(demonstrations, "demonstrations", top_k=n_demos)
    rng = np.random.default_rng(0)
    index = np.sort(rng.choice(len(expert), size=min(ACTION_SAMPLE_SIZE, len(expert)), replace=False))
    best = int(np.argmax(expert.episode_returns))
    end = int(np.cumsum(expert.episode_lengths)[best])
    tail = np.arange(max(end - min(TAIL_STATES, int(expert.episode_lengths[best])), 0), end)
    both = np.concatenate([index, tail])
    return expert.observations[both], expert.actions[both], len(index)


def _save_action_sample(expert_actions: np.ndarray, policy_actions: np.ndarray, n: int, job: RunJob) -> dict[str, Any]:
    """Policy and expert actions on the expert sample (``_expert_sample``'s order), saved for the report's t-SNE
    (``expert_actions``, ``policy_actions``: the first ``n``) and OOD heatmap (``tail_expert_actions``,
    ``tail_policy_actions``: the rest)."""
    path = Path(job.out_dir) / "actions" / f"{job.key}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    tail = {"tail_expert_actions": expert_actions[n:], "tail_policy_actions": policy_actions[n:]}
    expert_actions, policy_actions = expert_actions[:n], policy_actions[:n]
    np.savez_compressed(path, expert_actions=expert_actions, policy_actions=policy_actions, **tail)
    mse = float(np.mean(np.sum((policy_actions - expert_actions) ** 2, axis=-1)))
    return {"actions_file": str(path.relative_to(job.out_dir)), "demo_action_mse": mse}


def _record(
    job: RunJob, state: dict[str, Any], reference, action_sample: dict[str, Any], data: dict[str, str]
) -> dict[str, Any]:
    """The runs.jsonl line of a finished run (``data``: the fingerprints of its datasets)."""
    import sb3_adr

    profile, task, algorithm = job.profile, job.task, job.algorithm
    evaluations = state["evaluations"]
    scores = np.array([e["score"] for e in evaluations])
    last = evaluations[-profile.final_window :]
    density_info: dict[str, Any] = {}
    if job.density is not None:
        info_path = job.density.path.with_suffix(".json")
        info = json.loads(info_path.read_text()) if info_path.exists() else {}
        density_file = str(job.density.path.relative_to(job.out_dir))
        density_info = {"density_file": density_file, "density_wall_s": info.get("wall_s")}
    commit, changed_code = LOADED_CODE
    record = {
        "task": task.name,
        "algorithm": algorithm.name,
        "seed": job.seed,
        "profile": profile.name,
        "source": task.source,
        "suite": task.suite,
        "key": job.key,
        "settings_hash": job.settings_hash,
        "final_score": float(np.mean([e["score"] for e in last])),
        "final_window": len(last),
        "max_score": float(scores.max()),
        "max_score_protocol": "max over evaluations (the paper's protocol)",
        "evaluations": [[e["update"], e["score"]] for e in evaluations],
        "evaluation_std": [[e["update"], e["score_std"]] for e in evaluations],
        "evaluation_returns": [[e["update"], e["return"]] for e in evaluations],
        "env_id": task.env_id,
        "domain": task.domain,
        "dataset": task.dataset,
        "demonstrations": task.demonstrations,
        **data,
        "n_demos": task.n_demos,
        **noise_kwargs(task),
        **_algorithm_settings(algorithm),
        "reference": list(reference),
        "budget": profile.budget(),
        "wall_s": state["wall_s"],
        "eval_wall_s": state["eval_wall_s"],
        "resumed": state["resumed"],
        **density_info,
        **action_sample,
        "git_commit": commit,
        "git_dirty": None if changed_code is None else bool(changed_code),
        "git_changed_code": None if changed_code is None else list(changed_code),
        "sb3_adr_version": sb3_adr.__version__,
        "versions": library_versions(),
        "machine": {key: value for key, value in machine().items() if key != "hostname"},
        "command": job.command,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "pid": os.getpid(),
    }
    if any("state_distance" in e for e in evaluations):
        record["state_distance"] = [[e["update"], e["state_distance"]] for e in evaluations if "state_distance" in e]
    if "score" in state.get("checkpoint_selection", {}):  # a selection over the whole run (_select_checkpoint)
        record["selection_wall_s"] = state["selection_wall_s"]
        record["selection_distance"] = [[e["update"], e["selection_distance"]] for e in evaluations
                                        if "selection_distance" in e]  # fmt: skip
        record["checkpoint_selection"] = state["checkpoint_selection"]
    if task.success_rate:
        rates = [e["success_rate"] for e in evaluations]
        record["success_rates"] = [[e["update"], e["success_rate"]] for e in evaluations]
        record["final_success_rate"] = float(np.mean(rates[-profile.final_window :]))
        record["max_success_rate"] = float(np.max(rates))
    return record


def _algorithm_settings(algorithm) -> dict[str, Any]:
    """What the algorithm was: ADR's settings (its ``model_kwargs`` where it has some), or an oracle's d3rlpy
    algorithm and hyper-parameters."""
    if algorithm.engine == "sb3_adr":
        settings = {
            "objective": algorithm.objective,
            "ade_weight": algorithm.ade_weight,
            "policy_data": algorithm.policy_data,
        }
        return {**settings, "model_kwargs": algorithm.model_kwargs} if algorithm.model_kwargs else settings
    return {"objective": None, "engine_kwargs": algorithm.engine_kwargs, "policy_data": "all"}
