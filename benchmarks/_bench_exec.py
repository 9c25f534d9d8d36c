"""Running a plan: two passes, each one map over a standard ``concurrent.futures`` executor.

Pass 1 trains the estimator pairs the runs need (those not saved whole already), pass 2 the runs (with
``--stack-seeds``, the seed groups); a run whose estimator pair failed is not started, and a seed group that fails
is run again seed by seed. The executor is this process (``--jobs 1``), a ``ProcessPoolExecutor`` of spawned
workers (``--jobs N``), or Ray tasks of one CPU each (``--backend ray``, on one machine or a cluster): the same
two maps run on all three.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from _bench_plan import DensityJob, Plan, RunGroup, RunJob, stack_seeds

BENCH_DIR = Path(__file__).resolve().parent
BROKEN_POOL = (
    "not started: the process pool broke (a worker died, e.g. killed for memory); run the same command again to resume"
)


class InlineExecutor(Executor):
    """Runs each job in this process when it is submitted (``--jobs 1``): simplest to debug and to profile."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as error:  # reported like a worker's failure
            future.set_exception(error)
        return future


class RayExecutor(Executor):
    """Ray tasks of one CPU each, on a local Ray instance (``ray.init(num_cpus=jobs)``) or an existing cluster.

    Workers import the benchmark modules through ``PYTHONPATH`` (this folder and the repository root), and read
    and write ``--out`` directly: on a multi-node cluster, ``--out`` and the Minari datasets must be on a shared
    filesystem at the same paths, and sb3-adr installed on every node.
    """

    def __init__(self, jobs: int | None, address: str | None) -> None:
        try:
            import ray
        except ImportError as error:
            raise SystemExit("--backend ray needs Ray: pip install 'sb3-adr[ray]'") from error
        self.ray = ray
        pythonpath = os.pathsep.join([str(BENCH_DIR), str(BENCH_DIR.parent), os.environ.get("PYTHONPATH", "")])
        env_vars = {"PYTHONPATH": pythonpath.rstrip(os.pathsep), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        passed = ("MINARI_DATASETS_PATH", "HF_HUB_OFFLINE")
        env_vars.update({name: os.environ[name] for name in passed if name in os.environ})
        self._started = not ray.is_initialized()
        if self._started:
            kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env_vars}, "include_dashboard": False}
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=jobs, **kwargs)  # None: all the machine's CPUs, as --help says
        self._remotes: dict[Callable, Any] = {}

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if fn not in self._remotes:
            self._remotes[fn] = self.ray.remote(num_cpus=1, max_retries=0)(fn)
        return self._remotes[fn].remote(*args, **kwargs).future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._started:
            self.ray.shutdown()


def _init_worker() -> None:
    """Process-pool workers: one torch thread each (the pool, not torch, parallelises)."""
    import torch

    torch.set_num_threads(1)


def process_pool(jobs: int) -> ProcessPoolExecutor:
    """A local pool of ``jobs`` spawned workers (spawn: no torch state is forked)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    context = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_init_worker)


def make_executor(backend: str, jobs: int | None, address: str | None = None) -> Executor:
    """The executor of ``--backend`` / ``--jobs`` / ``--address``."""
    if backend == "ray":
        return RayExecutor(jobs, address)
    if backend != "local":
        raise SystemExit(f"Unknown --backend {backend!r}: choose local or ray.")
    return InlineExecutor() if (jobs or 1) <= 1 else process_pool(jobs)


def shutdown(executor: Executor, interrupted: bool = False) -> None:
    """Wait for the running jobs; when interrupted (Ctrl-C, SIGTERM), stop a pool's workers instead: they would go
    on training and writing checkpoints (each run resumes from its last one)."""
    if interrupted:
        for process in list((getattr(executor, "_processes", None) or {}).values()):
            process.terminate()
    executor.shutdown(wait=not interrupted, cancel_futures=True)


def map_jobs(executor: Executor, fn: Callable, jobs: Iterable, done: Callable[[Any, Any, str | None], None]) -> None:
    """``fn`` over ``jobs`` on ``executor``; ``done(job, result, error message or None)`` as each one ends.

    A job that is finished when ``submit`` returns (always with the inline executor of ``--jobs 1``, which runs it
    there) is reported before the next one is submitted, so that its record is written before the next run starts,
    not at the end of the pass, where a run cut off would take every finished record with it."""
    pending: dict[Future, Any] = {}
    jobs = list(jobs)
    for index, job in enumerate(jobs):
        try:
            future = executor.submit(fn, job)
        except BrokenProcessPool:  # no job can start any more: the others are failed, and said so
            for left in jobs[index:]:
                done(left, None, BROKEN_POOL)
            break
        if future.done():
            _report(future, job, done)
        else:
            pending[future] = job
    for future in as_completed(pending):
        _report(future, pending[future], done)


def _report(future: Future, job: Any, done: Callable[[Any, Any, str | None], None]) -> None:
    error = future.exception()
    if error is None:
        done(job, future.result(), None)
    else:
        done(job, None, BROKEN_POOL if isinstance(error, BrokenProcessPool) else _message(error))


def _message(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}"


@dataclass
class Outcome:
    """What the two passes gave: records of finished runs, failures (key -> message), the estimator pairs
    trained, and the seed groups that failed as a group (key -> message) and were run seed by seed instead."""

    records: list[dict] = field(default_factory=list)
    failures: dict[str, str] = field(default_factory=dict)
    density: dict[str, dict] = field(default_factory=dict)
    unstacked: dict[str, str] = field(default_factory=dict)


def run_plan(
    plan: Plan,
    executor: Executor,
    on_record: Callable[[dict], None],
    on_failure: Callable[[DensityJob | RunJob, str], None] | None = None,
    on_density: Callable[[dict], None] | None = None,
    stack: bool = False,
    execute_density: Callable | None = None,
    execute_runs: Callable | None = None,
) -> Outcome:
    """Pass 1 (the estimator pairs not saved yet), then pass 2 (the runs, or seed groups with ``stack``).

    ``on_record`` gets each finished run's record in this process (the driver appends it to runs.jsonl).
    ``execute_density`` / ``execute_runs`` default to the workers of ``_bench_density`` / ``_bench_worker``.
    """
    from _bench_density import density_is_current

    if execute_density is None:
        from _bench_density import execute_density
    if execute_runs is None:
        from _bench_worker import execute_runs
    outcome = Outcome()

    def fail(job: DensityJob | RunJob, message: str) -> None:
        outcome.failures[job.key] = message
        if on_failure is not None:
            on_failure(job, message)

    def density_done(job: DensityJob, result: dict | None, error: str | None) -> None:
        if error is not None:
            fail(job, error)
            return
        outcome.density[job.key] = result
        if on_density is not None:
            on_density(result)

    todo = [job for job in plan.density_jobs if not density_is_current(job)]
    map_jobs(executor, execute_density, todo, density_done)
    runs = []
    for run in plan.runs:
        if run.density is not None and run.density.key in outcome.failures:
            fail(run, outcome.failures[run.density.key])
        else:
            runs.append(run)
    seed_by_seed: list[RunJob] = []

    def runs_done(unit: RunJob | RunGroup, records: list[dict] | None, error: str | None) -> None:
        if error is None:
            for record in records:
                outcome.records.append(record)
                on_record(record)
        elif isinstance(unit, RunGroup) and error != BROKEN_POOL:
            # one seed's failure must not take the others down: run them one by one (each resumes from its
            # checkpoint; the failing one fails again, alone)
            outcome.unstacked[unit.key] = error
            seed_by_seed.extend(unit.runs)
        else:
            for run in unit.runs if isinstance(unit, RunGroup) else [unit]:
                fail(run, error)

    map_jobs(executor, execute_runs, stack_seeds(runs) if stack else runs, runs_done)
    map_jobs(executor, execute_runs, seed_by_seed, runs_done)
    return outcome


def interrupt_message() -> str:
    return (
        "Interrupted: finished runs are in runs.jsonl; unfinished runs resume from their last checkpoint when you "
        f"run the same command again ({' '.join(sys.argv)})."
    )
