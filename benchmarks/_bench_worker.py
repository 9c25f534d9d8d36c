"""What a worker does: train a pair of density estimators, or train and evaluate one run, resumably.

A run trains in chunks of ``eval_every`` policy updates (``ADR.learn(..., reset_num_timesteps=False)``); after
each chunk it evaluates ``eval_episodes`` episodes and writes a checkpoint (the model, the torch RNG state, the
density weights W and the evaluations so far). A killed run resumes from its last checkpoint and continues
exactly as if it had not been interrupted: the RNG state and W are restored, so the numbers are the same.
Workers run one torch thread each; their output goes to ``<out>/logs/<key>/``.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import warnings
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
from _bench_config import DensityJob, RunGroup, RunJob, Task, recorded_on_current_data
from _bench_io import (
    JobTaken,
    atomic_write,
    atomic_write_text,
    claim,
    code_version,
    latest_checkpoint,
    library_versions,
    machine,
    read_records,
    write_checkpoint,
)

LOADED_CODE = code_version()  # (commit, uncommitted code files) of the code this process runs: see code_version
ACTION_SAMPLE_SIZE = 1000  # expert states kept per run for report.py's Figure-2 analogue


def execute(job: DensityJob | RunJob | RunGroup) -> dict[str, Any]:
    """Entry point of every worker (process pool, Ray, or inline): run ``job``, return what the driver records.

    Each run is claimed first (``claim``): a run that another process is training, or has finished since this
    one planned it (same ``--out``), is left to it, under ``"left"`` (key -> why) instead of ``"records"``. An
    estimator pair another process is training is waited for, then reused.
    """
    import torch

    torch.set_num_threads(1)
    if isinstance(job, DensityJob):
        with _claim_or_wait(job.out_dir, f"density__{job.key}"):
            return {"kind": "density", "key": job.key, **train_density(job)}
    runs = list(job.runs) if isinstance(job, RunGroup) else [job]
    with ExitStack() as claims:
        mine, left = _claim_runs(runs, claims)
        records = train_group(RunGroup(tuple(mine))) if len(mine) > 1 else [train_run(run) for run in mine]
    kind = "group" if isinstance(job, RunGroup) else "run"
    return {"kind": kind, "key": job.key, "records": records, "left": left}


def _claim_runs(runs: list[RunJob], claims: ExitStack) -> tuple[list[RunJob], dict[str, str]]:
    """The runs this process now holds (until ``claims`` closes) and still has to train; the others, and why."""
    held, left = [], {}
    for run in runs:
        try:
            claims.enter_context(claim(run.out_dir, run.key))
            held.append(run)
        except JobTaken as taken:
            left[run.key] = f"left to another process: {taken}"
    records = read_records(Path(runs[0].out_dir) / "runs.jsonl") if held else []  # read once, after the claims
    mine = []
    for run in held:
        finished = finished_since_planned(run, records)
        if finished is not None:
            left[run.key] = f"left: another process finished it (runs.jsonl, {finished.get('finished_at')})"
        else:
            mine.append(run)
    return mine, left


def _claim_or_wait(out_dir: str, key: str):
    """The claim of ``key``; if another process holds it, say so on stderr and wait for it."""
    try:
        return claim(out_dir, key)
    except JobTaken as taken:
        print(f"{taken}: waiting for it", file=sys.stderr, flush=True)
        return claim(out_dir, key, wait=True)


def finished_since_planned(run: RunJob, records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The record (of ``records``, runs.jsonl as read now) another process appended for ``run`` on the task's
    current data after this one planned it (the planner dropped the runs that were finished then), or None."""
    for record in reversed(records):
        if record.get("key") == run.key and recorded_on_current_data(record, run.task):
            return record
    return None


# ------------------------------------------------------------------------------------------------ logging
class _RunLog:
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
def _datasets(task: Task):
    """D^ and the demonstrations dataset; downloads only for ``--source minari``."""
    from sb3_adr.data import resolve_dataset

    download = task.source == "minari"
    return resolve_dataset(task.dataset, "dataset", download), resolve_dataset(
        task.demonstrations, "demonstrations", download
    )


def _resolve(task: Task):
    """D^, the demonstrations dataset and the evaluation env; downloads only for ``--source minari``."""
    from sb3_adr.data import recover_env
    from sb3_adr.envs import make_env, register_robotics_envs

    dataset, demonstrations = _datasets(task)
    if task.env_id.startswith(("Adroit", "FrankaKitchen")):
        register_robotics_envs()
    try:
        env = recover_env(dataset)
    except ValueError:
        env = make_env(task.env_id)
    return dataset, demonstrations, env


def _fingerprints(dataset, demonstrations) -> dict[str, str]:
    """What data a run saw, by content (``dataset_fingerprint``): a dataset remade under the same id reads as
    other data in the records, and report.py flags a task whose runs saw different data."""
    from sb3_adr.datasets.info import dataset_fingerprint

    return {
        "dataset_fingerprint": dataset_fingerprint(dataset),
        "demonstrations_fingerprint": dataset_fingerprint(demonstrations),
    }


def _reference(task: Task, dataset) -> tuple[float, float]:
    from sb3_adr.evaluation import reference_scores

    return task.reference if task.reference is not None else reference_scores(dataset)


def _new_model(job: RunJob | DensityJob, dataset, demonstrations, env, objective: str, policy_data: str):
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
    )


# ------------------------------------------------------------------------------------------------ density
def density_is_current(job: DensityJob) -> bool:
    """Whether ``job``'s estimators, W and info are all saved (the info is written last: a kill while W was being
    computed leaves none), for the task's data as it is now and the profile's density settings."""
    info_path = job.path.with_suffix(".json")
    if not (job.path.exists() and info_path.exists() and _weights_path(job).exists()):
        return False
    return _trained_on_this_data(job, json.loads(info_path.read_text()))


def train_density(job: DensityJob) -> dict[str, Any]:
    """Train (or find already trained) the estimators of ``job`` and save them for ``density_from=``."""
    info_path = job.path.with_suffix(".json")
    info = json.loads(info_path.read_text()) if job.path.exists() and info_path.exists() else {}
    if density_is_current(job):
        return {"path": str(job.path), "wall_s": info.get("wall_s"), "reused": True}
    log = _RunLog(job.out_dir, f"density__{job.key}")
    try:
        if job.path.exists():
            _set_aside(job, info, log)
        dataset, demonstrations, env = _resolve(job.task)
        model = _new_model(job, dataset, demonstrations, env, objective="upper_bound", policy_data="all")
        model.set_logger(log.sb3_logger("density"))
        log.info("training the density estimators: %s steps, lambda=%s", job.profile.density_steps, job.ade_weight)
        start = time.time()
        model.pretrain_density()
        wall_s = time.time() - start
        model.logger.close()
        model.save_density(job.path)
        weights_start = time.time()
        _save_weights(job, model.compute_density_weights())
        info = {
            "wall_s": wall_s,
            "weights_wall_s": time.time() - weights_start,
            "density_steps": job.profile.density_steps,
            "density_settings": _density_settings(job),
            "ids": _data_ids(job.task),
            **_fingerprints(dataset, demonstrations),
        }
        atomic_write_text(info_path, json.dumps(info))
        log.info("saved %s in %.1f s (W in %.1f s)", job.path, wall_s, info["weights_wall_s"])
        env.close()
        return {"path": str(job.path), "wall_s": wall_s, "reused": False}
    finally:
        log.close()


def _data_ids(task: Task) -> list:
    """The data a density job (its estimators and W) was trained on."""
    return [task.dataset, task.demonstrations, task.n_demos]


def _density_settings(job: DensityJob) -> dict[str, Any]:
    """The profile's settings that shape the estimators and W (the density key names task, lambda and seed)."""
    profile = job.profile
    return json.loads(
        json.dumps(
            {
                "density_estimator": profile.density_estimator,
                "density_steps": profile.density_steps,
                "density_learning_rate": profile.density_learning_rate,
                "density_batch_size": profile.density_batch_size,
                "density_kwargs": dict(profile.density_kwargs),
                "n_importance_samples": profile.n_importance_samples,
            }
        )
    )


def _trained_on_this_data(job: DensityJob, info: dict[str, Any]) -> bool:
    """Whether saved estimators were trained on the task's data as it is now, with the profile's density settings:
    same ids, same fingerprints, same settings (a file that does not say, a dataset remade under the same id, or
    an edited budget, is not reused; files written before the settings were stored are compared on
    ``density_steps``)."""
    if info.get("ids") != _data_ids(job.task) or "dataset_fingerprint" not in info:
        return False
    settings, saved = _density_settings(job), info.get("density_settings")
    if saved is not None and saved != settings:
        return False
    if saved is None and info.get("density_steps") != settings["density_steps"]:
        return False
    now = _fingerprints(*_datasets(job.task))
    return all(info.get(key) == value for key, value in now.items())


def _set_aside(job: DensityJob, info: dict[str, Any], log: _RunLog) -> None:
    """Move estimators trained on other data (or on data they do not name) out of the way, kept, not deleted."""
    stamp = time.strftime("%Y%m%dT%H%M%S")
    folder = Path(job.out_dir) / "logs" / f"density__{job.key}"
    for path in (job.path, job.path.with_suffix(".json"), _weights_path(job), *folder.glob("density.*")):
        if path.exists():
            path.rename(path.with_name(f"{path.name}.other-data-{stamp}"))
    trained_on = [info.get("ids"), info.get("dataset_fingerprint"), info.get("demonstrations_fingerprint")]
    log.info("%s was trained on %s: set aside (.other-data-%s), training anew", job.path, trained_on, stamp)


def _weights_path(job: DensityJob) -> Path:
    return job.path.with_suffix(".weights.pt")


def _save_weights(job: DensityJob, weights) -> None:
    """W for all of D, computed once per estimator pair: every algorithm of the pair reuses it (the estimators are
    frozen, so W is the same for all of them; on a 1M-sample dataset it takes minutes to compute)."""
    import torch

    payload = {"density_weights": weights.cpu(), "ids": _data_ids(job.task)}
    atomic_write(_weights_path(job), lambda tmp: torch.save(payload, tmp))


def _load_weights(job: RunJob, model, log: _RunLog) -> None:
    """Give ``model`` the W of its density job, when that job saved it for this data (else ADR computes it)."""
    import torch

    if job.density is None or job.algorithm.objective in ("unweighted", "max_expert_density"):
        return
    path = _weights_path(job.density)
    if not path.exists():
        return
    payload = torch.load(path, weights_only=True)
    if payload.get("ids") != _data_ids(job.task):
        log.info("ignoring %s: it was computed for other data %s", path, payload.get("ids"))
        return
    model.density_weights = payload["density_weights"]
    log.info("density weights W from %s", path)


# ------------------------------------------------------------------------------------------------ evaluation
def _episode_seeds(seed: int, evaluation: int, n_episodes: int) -> list[int]:
    """Different, reproducible reset seeds for every evaluation (so a resumed run sees the same episodes)."""
    state = np.random.SeedSequence([seed, evaluation]).generate_state(n_episodes)
    return [int(s) for s in state]


def evaluate(model, env, task: Task, reference: tuple[float, float], seeds: list[int]) -> dict[str, float]:
    """Deterministic episodes: normalised score (x100), raw return and, for Adroit, the success rate."""
    from sb3_adr.evaluation import normalized_score

    returns, successes = [], []
    for episode_seed in seeds:
        obs, _ = env.reset(seed=episode_seed)
        total, succeeded, done = 0.0, False, False
        while not done:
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


# ------------------------------------------------------------------------------------------------ checkpoints
def _save_checkpoint(job: RunJob, model, state: dict[str, Any]) -> None:
    import torch

    def write(folder: Path) -> None:
        model.save(folder / "model.zip")
        tensors = _random_states(model)
        if model.density_weights is not None:
            tensors["density_weights"] = model.density_weights.cpu()
        torch.save(tensors, folder / "tensors.pt")
        (folder / "state.json").write_text(json.dumps(state))

    write_checkpoint(_checkpoint_dir(job), model.num_timesteps, write)


def _random_states(model) -> dict[str, Any]:
    """The global torch RNG and, where the model has one, ADR's own batch / latent-sample generator.

    ``ADR.save`` does not keep the generator's state (yet), so the checkpoint does: with it a resumed run draws
    the same batches as an uninterrupted one.
    """
    import torch

    states = {"rng": torch.get_rng_state()}
    generator = getattr(model, "_generator", None)
    if isinstance(generator, torch.Generator):
        states["generator"] = generator.get_state()
    return states


def _restore_random_states(model, tensors: dict[str, Any]) -> None:
    import torch

    torch.set_rng_state(tensors["rng"])
    generator = getattr(model, "_generator", None)
    if "generator" in tensors and isinstance(generator, torch.Generator):
        generator.set_state(tensors["generator"])


def _checkpoint_dir(job: RunJob) -> Path:
    return Path(job.out_dir) / "checkpoints" / job.key


def _load_checkpoint(job: RunJob, env, log: _RunLog):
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
    _restore_random_states(model, tensors)
    log.info("resumed from %s (%d updates, %d evaluations)", folder, model.num_timesteps, len(state["evaluations"]))
    return model, state


# ------------------------------------------------------------------------------------------------ a run
def train_run(job: RunJob, max_evaluations: int | None = None) -> dict[str, Any] | None:
    """Train and evaluate one run to its end (resuming a checkpoint if there is one) and return its record.

    :param job: the run
    :param max_evaluations: stop after this many evaluations in this call and return ``None`` (the run stays
        unfinished and resumes from its checkpoint next time); used to test resumption, and to time-slice
    """
    log = _RunLog(job.out_dir, job.key)
    try:
        if job.algorithm.engine == "d3rlpy":
            return _train_oracle_run(job, log, max_evaluations)
        return _train_run(job, log, max_evaluations)
    finally:
        log.close()


def _start_or_resume(job: RunJob, dataset, demonstrations, env, log: _RunLog):
    """The run's model and state: from its last checkpoint, or new; with a fresh SB3 logger for this segment.

    The state records the fingerprints of the data (``state["data"]``): a checkpoint made on other data under the
    same ids (a dataset remade since) is refused rather than trained on further.
    """
    data = _fingerprints(dataset, demonstrations)
    model, state = _load_checkpoint(job, env, log)
    if model is None:
        _set_aside_earlier_outputs(job, log)
        model = _new_model(job, dataset, demonstrations, env, job.algorithm.objective, job.algorithm.policy_data)
        _load_weights(job, model, log)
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


def _set_aside_earlier_outputs(job: RunJob, log: _RunLog) -> None:
    """A run starting afresh whose key ran before (its task now reads other datasets): keep the earlier run's
    action sample and SB3 progress files, renamed ``.earlier-<time>``, rather than overwrite them."""
    stamp = time.strftime("%Y%m%dT%H%M%S")
    earlier = [Path(job.out_dir) / "actions" / f"{job.key}.npz"]
    earlier += (Path(job.out_dir) / "logs" / job.key).glob("progress_0000000000.*")
    for path in earlier:
        if path.exists():
            path.rename(path.with_name(f"{path.name}.earlier-{stamp}"))
            log.info("kept %s of an earlier run as %s.earlier-%s", path.name, path.name, stamp)


def _train_run(job: RunJob, log: _RunLog, max_evaluations: int | None) -> dict[str, Any] | None:
    profile, task = job.profile, job.task
    dataset, demonstrations, env = _resolve(task)
    reference = _reference(task, dataset)
    model, state = _start_or_resume(job, dataset, demonstrations, env, log)
    state_start = len(state["evaluations"])
    try:
        for evaluation in range(state_start, profile.updates // profile.eval_every):
            if max_evaluations is not None and evaluation - state_start >= max_evaluations:
                log.info("stopping after %d evaluations as asked; the checkpoint resumes the run", max_evaluations)
                return None
            _train_chunk(job, model, state, env, reference, log)
    finally:
        model.logger.close()
        env.close()
    sample = _action_sample(_predictor(model), demonstrations, job)
    record = _record(job, state, reference, sample, state["data"])
    log.info("finished: final %.2f, max %.2f", record["final_score"], record["max_score"])
    return record


def _train_oracle_run(job: RunJob, log: _RunLog, max_evaluations: int | None) -> dict[str, Any] | None:
    """An oracle baseline (d3rlpy, true rewards) in its own virtual environment: same seeds, same record."""
    from _bench_oracle import run_oracle

    dataset, demonstrations, env = _resolve(job.task)
    env.close()  # the oracle environment makes its own from the spec (its gymnasium is another version)
    data = _fingerprints(dataset, demonstrations)
    _set_aside_earlier_outputs(job, log)  # (an unfinished oracle run has no action sample yet: only a finished one)
    reference = _reference(job.task, dataset)
    n_evaluations = job.profile.updates // job.profile.eval_every
    seeds = [_episode_seeds(job.seed, i, job.profile.eval_episodes) for i in range(n_evaluations)]
    expert_states, expert_actions = _expert_sample(demonstrations, job.task.n_demos)
    result = run_oracle(job, dataset, demonstrations, env.spec, reference, seeds, expert_states, log, max_evaluations)
    if result is None:
        log.info("stopping after %d evaluations as asked; the checkpoint resumes the run", max_evaluations)
        return None
    state, policy_actions = result
    state["settings_hash"] = job.settings_hash
    sample = _save_action_sample(expert_actions, policy_actions, job)
    record = {**_record(job, state, reference, sample, data), "engine": "d3rlpy", "d3rlpy_version": state.get("d3rlpy")}
    log.info("finished: final %.2f, max %.2f", record["final_score"], record["max_score"])
    return record


def _train_chunk(job: RunJob, model, state: dict[str, Any], env, reference, log: _RunLog) -> None:
    """``eval_every`` updates, one evaluation, one checkpoint."""
    profile = job.profile
    start = time.time()
    model.learn(profile.eval_every, reset_num_timesteps=model.num_timesteps == 0, log_interval=profile.log_interval)
    _evaluate_and_checkpoint(job, model, state, env, reference, log, time.time() - start)


def _evaluate_and_checkpoint(job: RunJob, model, state, env, reference, log: _RunLog, train_wall_s: float) -> None:
    eval_start = time.time()
    seeds = _episode_seeds(job.seed, len(state["evaluations"]), job.profile.eval_episodes)
    result = evaluate(model, env, job.task, reference, seeds)
    eval_wall_s = time.time() - eval_start
    state["evaluations"].append({"update": model.num_timesteps, **result})
    state["wall_s"] += train_wall_s + eval_wall_s
    state["eval_wall_s"] += eval_wall_s
    log.info("update %d: score %.2f +- %.2f", model.num_timesteps, result["score"], result["score_std"])
    _save_checkpoint(job, model, state)


# ------------------------------------------------------------------------------------------------ seeds stacked
def train_group(group: RunGroup) -> list[dict[str, Any]]:
    """The runs of ``group`` trained together (``sb3_adr.learn_stacked``), each evaluated, checkpointed and
    recorded as if it had run alone; each run's ``wall_s`` counts its share of the stacked training time.

    Runs resumed at different points are brought level: each chunk trains the runs with the fewest
    evaluations (all of them, after a kill that hit them together).
    """
    logs = [_RunLog(run.out_dir, run.key) for run in group.runs]
    try:
        return _train_group(group, logs)
    finally:
        for log in reversed(logs):  # each restores the warnings hook it replaced: undo them last-in, first-out
            log.close()


def _train_group(group: RunGroup, logs: list[_RunLog]) -> list[dict[str, Any]]:
    from sb3_adr import learn_stacked

    runs = list(group.runs)
    profile, task = runs[0].profile, runs[0].task
    dataset, demonstrations, env = _resolve(task)
    reference = _reference(task, dataset)
    started = [_start_or_resume(run, dataset, demonstrations, env, log) for run, log in zip(runs, logs)]
    models, states = [m for m, _ in started], [s for _, s in started]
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
                _evaluate_and_checkpoint(runs[i], models[i], states[i], env, reference, logs[i], share)
    finally:
        for model in models:
            model.logger.close()
        env.close()
    records = []
    for run, model, state, log in zip(runs, models, states, logs):
        sample = _action_sample(_predictor(model), demonstrations, run)
        record = {**_record(run, state, reference, sample, state["data"]), "stacked_seeds": seeds}
        log.info("finished: final %.2f, max %.2f", record["final_score"], record["max_score"])
        records.append(record)
    return records


def _predictor(model):
    """The policy's deterministic actions for a batch of observations."""
    return lambda observations: model.predict(observations, deterministic=True)[0]


def _expert_sample(demonstrations, n_demos: int) -> tuple[np.ndarray, np.ndarray]:
    """(Up to) 1000 states of D* and the expert's actions there: the same states for every algorithm of a task."""
    from sb3_adr.data import load_transitions

    expert = load_transitions(demonstrations, "demonstrations", top_k=n_demos)
    rng = np.random.default_rng(0)
    index = np.sort(rng.choice(len(expert), size=min(ACTION_SAMPLE_SIZE, len(expert)), replace=False))
    return expert.observations[index], expert.actions[index]


def _action_sample(predict, demonstrations, job: RunJob) -> dict[str, Any]:
    """Policy and expert actions on the expert sample, saved for report.py's Figure-2 analogue."""
    states, expert_actions = _expert_sample(demonstrations, job.task.n_demos)
    return _save_action_sample(expert_actions, predict(states), job)


def _save_action_sample(expert_actions: np.ndarray, policy_actions: np.ndarray, job: RunJob) -> dict[str, Any]:
    path = Path(job.out_dir) / "actions" / f"{job.key}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, expert_actions=expert_actions, policy_actions=policy_actions)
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
    if task.success_rate:
        rates = [e["success_rate"] for e in evaluations]
        record["success_rates"] = [[e["update"], e["success_rate"]] for e in evaluations]
        record["final_success_rate"] = float(np.mean(rates[-profile.final_window :]))
        record["max_success_rate"] = float(np.max(rates))
    return record


def _algorithm_settings(algorithm) -> dict[str, Any]:
    """What the algorithm was: ADR's settings, or an oracle's d3rlpy algorithm and hyper-parameters."""
    if algorithm.engine == "sb3_adr":
        return {
            "objective": algorithm.objective,
            "ade_weight": algorithm.ade_weight,
            "policy_data": algorithm.policy_data,
        }
    return {"objective": None, "engine_kwargs": algorithm.engine_kwargs, "policy_data": "all"}
