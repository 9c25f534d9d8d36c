"""Pass 1 of a benchmark: the estimator pairs (density estimators and W) that runs reuse.

An estimator pair is trained once per (task, n_demos, seed, lambda) and saved to ``<out>/density/<key>.pt`` with
W for all of D (``.weights.pt``) and an info file (``.json``: the data's ids and fingerprints, the density
settings): only a pair saved whole, for the data as it is now and these settings, is reused.

The info is written once the estimators are saved, beside the model as phase 1 left it (``.phase1.zip``, its
random generator included), and again once W is: a job stopped while W was being computed (minutes on a 2M-row
D, and a session's end stops whatever runs) computes only W when it runs again, the same W as had it not been
stopped. Estimators with no info, or with an info of other data or settings, are set aside and trained anew.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from _bench_config import Task
from _bench_data import RunLog, datasets, fingerprints, new_model, resolve
from _bench_io import atomic_write, atomic_write_text
from _bench_plan import DensityJob, RunJob


def execute_density(job: DensityJob) -> dict[str, Any]:
    """Pass 1's worker: train (or find trained) the estimator pair of ``job``; one torch thread."""
    import torch

    torch.set_num_threads(1)
    return {"key": job.key, **train_density(job)}


def density_is_current(job: DensityJob) -> bool:
    """Whether ``job``'s estimators, W and info are all saved, for the task's data as it is now and the profile's
    density settings."""
    info = _saved_info(job)
    return info is not None and _weights_path(job).exists() and _trained_on_this_data(job, info)


def train_density(job: DensityJob) -> dict[str, Any]:
    """Train (or find already trained) the estimators of ``job`` and save them for ``density_from=``; estimators
    saved whole for this data whose W was not computed get their W only (``"weights_only"``)."""
    if density_is_current(job):
        _phase1_path(job).unlink(missing_ok=True)  # stopped after W was saved, before it was removed
        return {"path": str(job.path), "wall_s": _saved_info(job).get("wall_s"), "reused": True}
    log = RunLog(job.out_dir, f"density__{job.key}")
    try:
        info = _saved_info(job)
        if info is not None and _phase1_path(job).exists() and _trained_on_this_data(job, info):
            model, env = _load_phase1(job, log)
            weights_only = True
        else:
            _set_aside(job, info, log)
            model, env, info = _train_estimators(job, log)
            weights_only = False
        weights_start = time.time()
        _save_weights(job, model.compute_density_weights())
        info["weights_wall_s"] = time.time() - weights_start
        atomic_write_text(job.path.with_suffix(".json"), json.dumps(info))
        _phase1_path(job).unlink()
        log.info("saved W for %s in %.1f s", job.path, info["weights_wall_s"])
        env.close()
        return {"path": str(job.path), "wall_s": info["wall_s"], "reused": False, "weights_only": weights_only}
    finally:
        log.close()


def _train_estimators(job: DensityJob, log: RunLog):
    """Phase 1: train and save the estimators, the model as phase 1 left it, and the info that names their data."""
    dataset, demonstrations, env = resolve(job.task)
    model = new_model(job, dataset, demonstrations, env, objective="upper_bound", policy_data="all")
    model.set_logger(log.sb3_logger("density"))
    log.info("training the density estimators: %s steps, lambda=%s", job.profile.density_steps, job.ade_weight)
    start = time.time()
    model.pretrain_density()
    wall_s = time.time() - start
    model.logger.close()
    model.save_density(job.path)
    model.save(_phase1_path(job))
    info = {
        "wall_s": wall_s,
        "density_steps": job.profile.density_steps,
        "density_settings": _density_settings(job),
        "ids": _data_ids(job.task),
        **fingerprints(dataset, demonstrations),
    }
    atomic_write_text(job.path.with_suffix(".json"), json.dumps(info))
    log.info("saved %s in %.1f s", job.path, wall_s)
    return model, env, info


def _data_ids(task: Task) -> list:
    """The data a density job (its estimators and W) was trained on."""
    noise = [task.demonstrations_action_noise] if task.demonstrations_action_noise else []  # as before without
    return [task.dataset, task.demonstrations, task.n_demos, *noise]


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
    now = fingerprints(*datasets(job.task))
    return all(info.get(key) == value for key, value in now.items())


def _set_aside(job: DensityJob, info: dict[str, Any] | None, log: RunLog) -> None:
    """Move whatever a job of this key left (estimators of other data or settings, or estimators whose info was
    never written) out of the way, kept, not deleted."""
    stamp = time.strftime("%Y%m%dT%H%M%S")
    folder = Path(job.out_dir) / "logs" / f"density__{job.key}"
    saved = (job.path, job.path.with_suffix(".json"), _weights_path(job), _phase1_path(job))
    if not any(path.exists() for path in saved):
        return
    for path in (*saved, *folder.glob("density.*")):
        if path.exists():
            path.rename(path.with_name(f"{path.name}.other-data-{stamp}"))
    info = info or {}
    trained_on = [info.get("ids"), info.get("dataset_fingerprint"), info.get("demonstrations_fingerprint")]
    log.info("%s was trained on %s: set aside (.other-data-%s), training anew", job.path, trained_on, stamp)


def _saved_info(job: DensityJob) -> dict[str, Any] | None:
    """The info of ``job``'s saved estimators, if both are there."""
    info_path = job.path.with_suffix(".json")
    return json.loads(info_path.read_text()) if job.path.exists() and info_path.exists() else None


def _phase1_path(job: DensityJob) -> Path:
    return job.path.with_suffix(".phase1.zip")


def _load_phase1(job: DensityJob, log: RunLog):
    """The model as phase 1 left it (estimators and random generator), on the task's data, to compute W."""
    from sb3_adr import ADR

    dataset, demonstrations, env = resolve(job.task)
    model = ADR.load(_phase1_path(job), env=env, device="cpu", dataset=dataset, demonstrations=demonstrations)
    log.info("estimators of %s saved whole, W not: computing W only", job.path)
    return model, env


def _weights_path(job: DensityJob) -> Path:
    return job.path.with_suffix(".weights.pt")


def _save_weights(job: DensityJob, weights) -> None:
    """W for all of D, computed once per estimator pair: every algorithm of the pair reuses it (the estimators are
    frozen, so W is the same for all of them; on a 1M-sample dataset it takes minutes to compute)."""
    import torch

    payload = {"density_weights": weights.cpu(), "ids": _data_ids(job.task)}
    atomic_write(_weights_path(job), lambda file: torch.save(payload, file))


def load_weights(job: RunJob, model, log: RunLog) -> None:
    """Give ``model`` the W of its density job, when that job saved it for this data (else ADR computes it)."""
    import torch

    from sb3_adr.objectives import get_objective

    if job.density is None or not get_objective(job.algorithm.objective).uses_weights:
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
