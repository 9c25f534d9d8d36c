"""The datasets of a batch, before any worker starts: made where a task list has a maker (embedded, synthetic),
downloaded for ``--source minari``, and checked against the fingerprints its recorded runs saw."""

from __future__ import annotations

import shlex
from pathlib import Path

from _bench_config import Task
from _bench_plan import recorded_on_current_data


def _missing_ids(task: Task) -> list[str]:
    from sb3_adr.datasets.writer import dataset_exists

    return [dataset_id for dataset_id in task.dataset_ids if not dataset_exists(dataset_id)]


def _make_datasets(task: Task, progress: bool = True) -> None:
    """Create a task's missing datasets with its task list's maker (embedded / synthetic)."""
    import importlib

    prefix = task.dataset.split("/")[0]
    if task.maker not in ("embedded", "synthetic"):
        return
    try:
        module = importlib.import_module(f"sb3_adr.datasets.{task.maker}")
    except ImportError as error:
        raise SystemExit(f"sb3_adr.datasets.{task.maker} is unavailable ({error}); cannot make {task.name}") from error
    if task.maker == "embedded":
        print(f"making the embedded datasets under {prefix}/ (once; about a minute) ...", flush=True)
        module.make_embedded_datasets(prefix=prefix, progress=progress)
    else:
        print(f"making the synthetic {task.env_id} datasets under {prefix}/ ...", flush=True)
        module.make_synthetic_datasets(task.env_id, prefix=prefix, progress=progress)


def _download(task: Task) -> str | None:
    """Download a ``--source minari`` task's missing datasets; the reason it cannot run, or ``None``."""
    from sb3_adr.data import DatasetNotFoundError, resolve_dataset

    for role, dataset_id in [("dataset", task.dataset), ("demonstrations", task.demonstrations)]:
        try:
            resolve_dataset(dataset_id, role, download=True)
        except DatasetNotFoundError as error:
            return str(error)
    return None


def prepare_datasets(tasks: list[Task], progress: bool = True) -> tuple[list[Task], dict[str, str]]:
    """Tasks whose data is there (made on the spot where a maker exists, with progress bars if ``progress``), and
    why the others are skipped.

    ``--source minari`` datasets are downloaded here, once, before any worker starts (where the network allows).
    """
    ready, skipped = [], {}
    made: set[tuple[str | None, str]] = set()
    for task in tasks:
        if task.source == "minari":
            error = _download(task)
            if error:
                skipped[task.name] = error
            else:
                ready.append(task)
            continue
        missing = _missing_ids(task)
        if missing and task.maker and (task.maker, task.env_id) not in made:
            made.add((task.maker, task.env_id))
            _make_datasets(task, progress)
            missing = _missing_ids(task)
        if missing:
            from sb3_adr.datasets.make import id_version

            version = id_version(missing[0])
            version_option = f" --version {version}" if version else ""
            hint = (task.hint or "").format(env_id=task.env_id, dataset_id=missing[0], version_option=version_option)
            skipped[task.name] = f"missing dataset(s) {missing}" + (f": {hint}" if hint else "")
            continue
        ready.append(task)
    return ready, skipped


def changed_data(tasks: list[Task], records: list[dict], runs_path: Path | str = "runs.jsonl") -> dict[str, str]:
    """Tasks whose datasets now hold other data than when their recorded runs saw them (the records'
    ``dataset_fingerprint``), and why: running more of them would put results on two datasets under one name."""
    from sb3_adr.datasets.info import dataset_fingerprint

    changed = {}
    for task in tasks:
        runs = [
            record
            for record in records
            if record.get("dataset_fingerprint")
            and (record.get("task"), record.get("source")) == (task.name, task.source)
            and recorded_on_current_data(record, task)
        ]
        seen = {(record["dataset_fingerprint"], record.get("demonstrations_fingerprint")) for record in runs}
        if not seen:
            continue
        now = (dataset_fingerprint(task.dataset), dataset_fingerprint(task.demonstrations))
        if seen - {now}:
            was = ", ".join(" / ".join(str(f) for f in pair) for pair in sorted(seen - {now}, key=str))
            other = [
                record
                for record in runs
                if (record["dataset_fingerprint"], record.get("demonstrations_fingerprint")) != now
            ]
            changed[task.name] = (
                f"its datasets {task.dataset} / {task.demonstrations} hold other data (fingerprints "
                f"{now[0]} / {now[1]}) than its runs recorded in {runs_path} saw ({was}); more runs would mix the "
                f"two.{_other_cpu_note(other)} Remake the data the runs saw, or give the new datasets a new version "
                "(`sb3-adr datasets make --version N`) and name them in the task list, or use another --out"
            )
    return changed


def _other_cpu_note(records: list[dict]) -> str:
    """Why remade data can differ although its recipe did not: those runs were made on another CPU, or on this
    CPU model with other kernels (the same actors and seeds can roll out other episodes; docs/datasets.md).
    Records that do not say where they were made (before 2026-12-16) are not blamed."""
    from sb3_adr.machine import cpu_kernels, cpu_model

    here, here_kernels = cpu_model(), cpu_kernels()
    elsewhere = set()
    kernel_sets = set()
    for record in records:
        where = record.get("machine") or {}
        cpu, kernels = where.get("cpu_model"), where.get("kernels") or {}
        if cpu is None:
            continue
        differ = sorted(k for k, v in kernels.items() if k in here_kernels and v != here_kernels[k])
        if differ:
            kernel_sets.add(tuple(sorted(kernels.items())))
        if cpu != here:
            elsewhere.add(cpu)
        elif differ:
            elsewhere.add(f"{cpu} with other {', '.join(differ)} kernels")
    if not elsewhere:
        return ""
    return (
        f" Those runs were made on {'; '.join(sorted(elsewhere))} and this machine is {here or 'an unknown CPU'}: "
        "datasets rolled out again on another CPU can hold other episodes (docs/datasets.md, 'Remaking on another "
        "machine')." + (_kernel_settings_note(dict(next(iter(kernel_sets)))) if len(kernel_sets) == 1 else "")
    )


def _kernel_settings_note(kernels: dict) -> str:
    """How to choose those runs' kernels here (a CPU with AVX-512 runs the AVX2 ones), or which cannot be."""
    from sb3_adr.machine import kernel_settings

    settings, unreachable = kernel_settings(kernels)
    if unreachable:
        return f" Their {', '.join(unreachable)} kernels cannot be chosen on this machine."
    if not settings:
        return ""
    assignments = " ".join(f"{name}={shlex.quote(value)}" for name, value in settings.items())
    return (
        f" This machine can choose their kernels: remake the datasets (--force) with `{assignments}` set, check their "
        "fingerprints (`sb3-adr datasets info ID`), and run the benchmark with the same settings."
    )
