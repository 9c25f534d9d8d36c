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
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from _bench_config import DensityJob, Plan, RunGroup, RunJob, stack_seeds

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

    def submit(self, job: DensityJob | RunJob | RunGroup) -> Future:
        future: Future = Future()
        try:
            future.set_result(self.execute(job))
        except Exception as error:  # reported by the scheduling loop like a worker's failure
            future.set_exception(error)
        return future

    def shutdown(self, interrupted: bool = False) -> None:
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

    def submit(self, job: DensityJob | RunJob | RunGroup) -> Future:
        return self.pool.submit(self.execute, job)

    def shutdown(self, interrupted: bool = False) -> None:
        """Wait for the running jobs; when interrupted (Ctrl-C, SIGTERM), stop the workers instead: they would
        go on training and writing checkpoints (each run resumes from its last one)."""
        if interrupted:
            for process in list(getattr(self.pool, "_processes", {}).values()):
                process.terminate()
        self.pool.shutdown(wait=not interrupted, cancel_futures=True)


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
                ray.init(num_cpus=jobs, **kwargs)  # None: all the machine's CPUs, as --help says
        self.slots = jobs or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.remote = ray.remote(num_cpus=1, max_retries=0)(execute)

    def submit(self, job: DensityJob | RunJob | RunGroup) -> Future:
        return self.remote.remote(job).future()

    def shutdown(self, interrupted: bool = False) -> None:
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
    """What the loop saw: records of finished runs, failures (key -> message), runs left to another process that
    shares the output folder (key -> why), density job results, and the seed groups that failed as a group
    (key -> message) and were run seed by seed instead."""

    records: list[dict] = field(default_factory=list)
    failures: dict[str, str] = field(default_factory=dict)
    left: dict[str, str] = field(default_factory=dict)
    density: dict[str, dict] = field(default_factory=dict)
    unstacked: dict[str, str] = field(default_factory=dict)  # seed groups that failed and ran seed by seed


def _dependencies(unit: RunJob | RunGroup) -> list[str]:
    if isinstance(unit, RunGroup):
        return sorted(unit.density_keys)
    return [] if unit.density is None else [unit.density.key]


def _initial_queue(plan: Plan, done_density: set[str], stack: bool) -> tuple[list, list[tuple[RunJob | RunGroup, set]]]:
    """Density jobs interleaved with the units (runs, or seed groups with ``stack``) that need none, in plan order;
    the rest wait on their density jobs (pairs of a unit and the keys it still waits for, in plan order)."""
    density_jobs = {job.key: job for job in plan.density_jobs}
    units: list[RunJob | RunGroup] = stack_seeds(plan.runs) if stack else list(plan.runs)
    queue: list[DensityJob | RunJob | RunGroup] = []
    waiting: list[tuple[RunJob | RunGroup, set]] = []
    queued_density: set[str] = set()
    for unit in units:
        pending = [key for key in _dependencies(unit) if key not in done_density]
        if not pending:
            queue.append(unit)
            continue
        for key in pending:
            if key not in queued_density:
                queue.append(density_jobs[key])
                queued_density.add(key)
        waiting.append((unit, set(pending)))
    return queue, waiting


def _fail_unstarted(queue: list, waiting: list[tuple[RunJob | RunGroup, set]], fail: Callable) -> None:
    message = (
        "not started: the process pool broke (a worker died, e.g. killed for memory); run the same command "
        "again to resume"
    )
    units = [*queue, *(unit for unit, _ in waiting)]
    for unit in units:
        for job in unit.runs if isinstance(unit, RunGroup) else [unit]:
            fail(job, message)
    queue.clear()
    waiting.clear()


def _release(waiting: list[tuple[RunJob | RunGroup, set]], done_key: str | None) -> list[RunJob | RunGroup]:
    """Mark density job ``done_key`` finished; remove and return (in plan order) the units with nothing pending."""
    for _, pending in waiting:
        pending.discard(done_key)
    ready = [unit for unit, pending in waiting if not pending]
    waiting[:] = [(unit, pending) for unit, pending in waiting if pending]
    return ready


def _drop_dependents(waiting: list[tuple[RunJob | RunGroup, set]], failed_key: str) -> list[RunJob]:
    """The runs that need the failed density job ``failed_key``, removed from ``waiting``; a seed group keeps
    its other seeds (as a smaller group, or a single run), still waiting on their own density jobs."""
    failed: list[RunJob] = []
    kept: list[tuple[RunJob | RunGroup, set]] = []
    for unit, pending in waiting:
        runs = list(unit.runs) if isinstance(unit, RunGroup) else [unit]
        lost = [run for run in runs if run.density is not None and run.density.key == failed_key]
        failed += lost
        rest = [run for run in runs if run not in lost]
        if rest:
            smaller = RunGroup(tuple(rest)) if len(rest) > 1 else rest[0]
            kept.append((smaller, pending - {failed_key}))
    waiting[:] = kept
    return failed


def run_plan(
    plan: Plan,
    executor,
    on_record: Callable[[dict], None],
    on_failure: Callable[[DensityJob | RunJob, str], None] | None = None,
    on_density: Callable[[dict], None] | None = None,
    stack: bool = False,
    on_left: Callable[[str, str], None] | None = None,
) -> Outcome:
    """Run every job of ``plan`` on ``executor``; ``on_record`` gets each finished run's record (in the driver),
    ``on_left`` the key of each run a worker left to another process, and why.

    With ``stack``, the seeds of one (task, algorithm) train together as one batched model (``RunGroup``).
    """
    from _bench_worker import density_is_current  # reads the data's fingerprints: only where runs are planned

    # Only estimators saved whole, for this data and these settings, count as done; others are (re)trained, and
    # train_density sets the old files aside.
    done_density = {job.key for job in plan.density_jobs if density_is_current(job)}
    queue, waiting = _initial_queue(plan, done_density, stack)
    in_flight: dict[Future, DensityJob | RunJob | RunGroup] = {}
    outcome = Outcome()

    def fail(job: DensityJob | RunJob, message: str) -> None:
        outcome.failures[job.key] = message
        if on_failure is not None:
            on_failure(job, message)

    while queue or in_flight:
        while queue and len(in_flight) < executor.slots:
            job = queue.pop(0)
            try:
                in_flight[executor.submit(job)] = job
            except BrokenProcessPool:  # a worker died (out of memory?): no job can start any more
                queue.insert(0, job)
                break
        if not in_flight:  # the pool broke: what is left is not run, and said so (a rerun resumes it)
            _fail_unstarted(queue, waiting, fail)
            break
        finished, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
        for future in finished:
            job = in_flight.pop(future)
            error = future.exception()
            if isinstance(job, DensityJob):
                if error is None:
                    outcome.density[job.key] = future.result()
                    if on_density is not None:
                        on_density(future.result())
                    queue[:0] = _release(waiting, job.key)
                else:
                    message = f"{type(error).__name__}: {error}"
                    fail(job, message)
                    for run in _drop_dependents(waiting, job.key):
                        fail(run, message)
                    queue[:0] = _release(waiting, None)
                continue
            if error is not None:
                message = f"{type(error).__name__}: {error}"
                if isinstance(job, RunGroup):
                    # one seed's failure must not take the others down: run them one by one (each resumes from
                    # its checkpoint; the failing one fails again, alone)
                    outcome.unstacked[job.key] = message
                    queue[:0] = list(job.runs)
                else:
                    fail(job, message)
                continue
            for record in future.result()["records"]:
                outcome.records.append(record)
                on_record(record)
            for key, why in future.result().get("left", {}).items():
                outcome.left[key] = why
                if on_left is not None:
                    on_left(key, why)
    return outcome


def interrupt_message() -> str:
    return (
        "Interrupted: finished runs are in runs.jsonl; unfinished runs resume from their last checkpoint when you "
        f"run the same command again ({' '.join(sys.argv)})."
    )
