"""Executing a plan: inline, on a local process pool, or on Ray, with density jobs scheduled before their runs.

All three backends hand out ``concurrent.futures.Future`` objects (Ray's ``ObjectRef.future()``), so one
scheduling loop serves them: at most ``slots`` jobs are in flight; a run that needs density estimators waits until
its density job is done; the runs of a finished density job go to the front of the queue, so that results arrive
early instead of after every estimator of the benchmark has been trained.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from _bench_config import DensityJob, Plan, RunJob

BENCH_DIR = Path(__file__).resolve().parent


def _init_worker() -> None:
    """Process-pool workers: one torch thread each (the pool, not torch, parallelises)."""
    import torch

    torch.set_num_threads(1)


class InlineExecutor:
    """Runs each job in this process when it is submitted (``--jobs 1``): simplest to debug and to profile."""

    slots = 1

    def __init__(self, execute: Callable[[Any], dict]) -> None:
        self.execute = execute

    def submit(self, job: DensityJob | RunJob) -> Future:
        future: Future = Future()
        try:
            future.set_result(self.execute(job))
        except Exception as error:  # reported by the scheduling loop like a worker's failure
            future.set_exception(error)
        return future

    def shutdown(self) -> None:
        pass


class PoolExecutor:
    """A local process pool of ``jobs`` spawned workers (spawn: no torch state is forked)."""

    def __init__(self, execute: Callable[[Any], dict], jobs: int) -> None:
        self.execute = execute
        self.slots = jobs
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        os.environ.setdefault("MKL_NUM_THREADS", "1")
        self.pool = ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
        )

    def submit(self, job: DensityJob | RunJob) -> Future:
        return self.pool.submit(self.execute, job)

    def shutdown(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray tasks of one CPU each, on a local Ray instance (``ray.init(num_cpus=jobs)``) or an existing cluster.

    Workers import the benchmark modules through ``PYTHONPATH`` (this folder and the repository root), and read
    and write ``--out`` directly: on a multi-node cluster, ``--out`` and the Minari datasets must be on a shared
    filesystem at the same paths, and sb3-adr installed on every node.
    """

    def __init__(self, execute: Callable[[Any], dict], jobs: int | None, address: str | None) -> None:
        try:
            import ray
        except ImportError as error:
            raise SystemExit("--backend ray needs Ray: pip install 'sb3-adr[ray]'") from error
        self.ray = ray
        pythonpath = os.pathsep.join([str(BENCH_DIR), str(BENCH_DIR.parent), os.environ.get("PYTHONPATH", "")])
        env_vars = {"PYTHONPATH": pythonpath.rstrip(os.pathsep), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        for name in ("MINARI_DATASETS_PATH", "HF_HUB_OFFLINE"):
            if name in os.environ:
                env_vars[name] = os.environ[name]
        self._started = not ray.is_initialized()
        if self._started:
            kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env_vars}, "include_dashboard": False}
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=jobs or 1, **kwargs)
        self.slots = jobs or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.remote = ray.remote(num_cpus=1, max_retries=0)(execute)

    def submit(self, job: DensityJob | RunJob) -> Future:
        return self.remote.remote(job).future()

    def shutdown(self) -> None:
        if self._started:
            self.ray.shutdown()


def make_executor(execute: Callable[[Any], dict], backend: str, jobs: int | None, address: str | None = None):
    """The executor of ``--backend`` / ``--jobs`` / ``--address``."""
    if backend == "ray":
        return RayExecutor(execute, jobs, address)
    if backend != "local":
        raise SystemExit(f"Unknown --backend {backend!r}: choose local or ray.")
    if (jobs or 1) <= 1:
        return InlineExecutor(execute)
    return PoolExecutor(execute, jobs)


# ------------------------------------------------------------------------------------------------ scheduling
@dataclass
class Outcome:
    """What the loop saw: records of finished runs, failures (key -> message), density job results."""

    records: list[dict] = field(default_factory=list)
    failures: dict[str, str] = field(default_factory=dict)
    density: dict[str, dict] = field(default_factory=dict)


def _initial_queue(plan: Plan, done_density: set[str]) -> tuple[list, dict[str, list[RunJob]]]:
    """Density jobs interleaved with the runs that need none, in plan order; the rest wait on their density job."""
    queue: list[DensityJob | RunJob] = []
    waiting: dict[str, list[RunJob]] = {}
    queued_density: set[str] = set()
    for run in plan.runs:
        if run.density is None or run.density.key in done_density:
            queue.append(run)
            continue
        if run.density.key not in queued_density:
            queue.append(run.density)
            queued_density.add(run.density.key)
        waiting.setdefault(run.density.key, []).append(run)
    return queue, waiting


def run_plan(
    plan: Plan,
    executor,
    on_record: Callable[[dict], None],
    on_failure: Callable[[DensityJob | RunJob, str], None] | None = None,
    on_density: Callable[[dict], None] | None = None,
) -> Outcome:
    """Run every job of ``plan`` on ``executor``; ``on_record`` gets each finished run's record (in the driver)."""
    done_density = {job.key for job in plan.density_jobs if job.path.exists()}
    queue, waiting = _initial_queue(plan, done_density)
    in_flight: dict[Future, DensityJob | RunJob] = {}
    outcome = Outcome()
    while queue or in_flight:
        while queue and len(in_flight) < executor.slots:
            job = queue.pop(0)
            in_flight[executor.submit(job)] = job
        finished, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
        for future in finished:
            job = in_flight.pop(future)
            error = future.exception()
            if error is not None:
                message = f"{type(error).__name__}: {error}"
                dependents = waiting.pop(job.key, []) if isinstance(job, DensityJob) else []
                for failed in [job, *dependents]:
                    outcome.failures[failed.key] = message
                    if on_failure is not None:
                        on_failure(failed, message)
                continue
            result = future.result()
            if isinstance(job, DensityJob):
                outcome.density[job.key] = result
                queue[:0] = waiting.pop(job.key, [])
                if on_density is not None:
                    on_density(result)
            else:
                outcome.records.append(result["record"])
                on_record(result["record"])
    return outcome


def interrupt_message() -> str:
    return (
        "Interrupted: finished runs are in runs.jsonl; unfinished runs resume from their last checkpoint when you "
        f"run the same command again ({' '.join(sys.argv)})."
    )
