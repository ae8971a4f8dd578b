"""Map a pure per-item job over items: serially, on local processes, or on Ray.

A job is "module:function" plus JSON keyword arguments; it runs in a fresh child process
(`cuboidmaps.blender.run_job`, which may import bpy) and returns a JSON-able dict. The executor
only schedules; the job is the same whichever executor runs it, so its outputs are too.

- serial: one child at a time, in job order, each with `threads` Cycles threads (default:
  `workers`, so the machine's cores all go to the one render);
- local: `workers` children at a time, one subprocess per job (launched from threads, never a
  process pool: one crashed worker breaks a ProcessPoolExecutor for every pending job and a
  multiprocessing.Pool never returns), each with `threads` threads (default 1);
- ray: one Ray task per job, `@ray.remote(max_calls=1)` so every task gets a fresh worker, on a
  local Ray instance of `workers` CPUs that the executor starts and stops (or on the cluster
  named by RAY_ADDRESS, left running); each task runs the job through `run_job` too.

A failed attempt (crash, non-zero exit, exception, timeout) is retried up to `retries` times
(Ray: `max_retries` for dead workers plus `retry_exceptions`); a job that still fails is
reported in its JobResult and the others complete. A tqdm progress bar counts finished jobs.
The child is killed by the kernel if the process that started it dies (see blender_job), so a
killed driver leaves no orphan renders behind.
"""
from __future__ import annotations

import os
import signal
import sys
import tempfile
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from tqdm import tqdm

from . import blender
from .errors import UsageError

EXECUTORS = ("serial", "local", "ray")


@dataclass(frozen=True)
class Job:
    """One item's work: `key` names it in reports (unique), `target` is "module:function",
    `kwargs` its JSON-able keyword arguments."""

    key: str
    target: str
    kwargs: dict


@dataclass
class JobResult:
    """What became of a job: ok and the function's result, or the last attempt's error;
    attempts made (1 = no retry); wall seconds from the first start to the end."""

    key: str
    ok: bool
    result: dict | None
    error: str | None
    attempts: int
    seconds: float


def check_options(executor: str, workers: int, retries: int, threads: int | None = None) -> None:
    """Raise UsageError for an unknown executor, workers < 1, retries < 0 or threads < 1."""
    if executor not in EXECUTORS:
        raise UsageError(None, "--executor", f"expected one of {', '.join(EXECUTORS)}, got {executor!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise UsageError(None, "--workers", f"must be an integer >= 1, got {workers!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise UsageError(None, "--retries", f"must be an integer >= 0, got {retries!r}")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise UsageError(None, "--threads", f"must be an integer >= 1, got {threads!r}")


def run_jobs(jobs: Iterable[Job], *, executor: str = "serial", workers: int = 1, threads: int | None = None,
             retries: int = 2, timeout: float | None = None, progress: bool = True, desc: str = "jobs",
             on_result: Callable[[JobResult], None] | None = None) -> list[JobResult]:
    """Run every job; returns one JobResult per job, in the jobs' order.

    executor: "serial" | "local" | "ray"; workers: jobs at a time (serial: 1, with `workers`
    threads each unless `threads` is given); retries: extra attempts per failed job; timeout:
    seconds per attempt (None: no limit); on_result: called in this process as each job ends.
    """
    jobs = list(jobs)
    check_options(executor, workers, retries, threads)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"job keys must be unique, repeated: {dup[:5]}")
    if threads is None:
        threads = workers if executor == "serial" else 1
    if not jobs:
        return []
    bar = tqdm(total=len(jobs), desc=desc, unit="job", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    results: dict[str, JobResult] = {}
    failed = 0

    def done(r: JobResult) -> None:
        nonlocal failed
        results[r.key] = r
        failed += not r.ok
        bar.update(1)
        if failed:
            bar.set_postfix(failed=failed)
        if on_result is not None:
            on_result(r)

    try:
        if executor == "serial":
            for j in jobs:
                done(_attempts(j, threads, retries, timeout))
        elif executor == "local":
            _run_local(jobs, workers, threads, retries, timeout, done)
        else:
            _run_ray(jobs, workers, threads, retries, timeout, done)
    finally:
        bar.close()
    return [results[k] for k in keys]


def _attempts(job: Job, threads: int, retries: int, timeout: float | None) -> JobResult:
    """Run a job in a fresh child, retrying failed attempts."""
    t0 = time.perf_counter()
    err = None
    for attempt in range(1, retries + 2):
        try:
            res = blender.run_job(job.target, job.kwargs, timeout=timeout, threads=threads)
            return JobResult(job.key, True, res, None, attempt, time.perf_counter() - t0)
        except blender.BlenderJobError as e:
            err = e.message
    return JobResult(job.key, False, None, err, retries + 1, time.perf_counter() - t0)


def _run_local(jobs, workers, threads, retries, timeout, done) -> None:
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="cuboidmaps-job")
    try:
        pending = {pool.submit(_attempts, j, threads, retries, timeout) for j in jobs}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                done(f.result())
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _ray_job(target: str, kwargs: dict, threads: int, timeout: float | None, attempts_dir: str, key: str) -> dict:
    """Body of one Ray task: note the attempt, then run the job in its own child process."""
    try:
        Path(attempts_dir, f"{key}.{uuid.uuid4().hex}").touch()
    except OSError:  # attempts are only counted where the driver's temporary folder is visible
        pass
    return blender.run_job(target, kwargs, timeout=timeout, threads=threads)


def _ray_error(e: Exception, target: str) -> str:
    """The job's own message out of a Ray error (the exception itself does not always
    survive Ray's serialisation; its text does), worded as the other executors word it."""
    lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "BlenderJobError:" in ln:
            msg = ln.split("BlenderJobError:", 1)[1].strip(" :")
            return msg[len(target) + 2:] if msg.startswith(f"{target}: ") else msg
    return lines[-1] if lines else type(e).__name__


def _run_ray(jobs, workers, threads, retries, timeout, done) -> None:
    import logging

    import ray

    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        started = True
    attempts_dir = tempfile.mkdtemp(prefix="cuboidmaps-ray-attempts-")
    task = ray.remote(max_calls=1, max_retries=retries, retry_exceptions=True, num_cpus=threads)(_ray_job)
    try:
        t0 = {}
        refs = {}
        for j in jobs:
            ref = task.remote(j.target, j.kwargs, threads, timeout, attempts_dir, j.key)
            refs[ref] = j
            t0[j.key] = time.perf_counter()
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                j = refs[ref]
                n = max(1, len(list(Path(attempts_dir).glob(f"{j.key}.*"))))
                try:
                    res = ray.get(ref)
                    done(JobResult(j.key, True, res, None, n, time.perf_counter() - t0[j.key]))
                except Exception as e:  # RayTaskError (the job failed) or a dead worker, after retries
                    done(JobResult(j.key, False, None, _ray_error(e, j.target), n, time.perf_counter() - t0[j.key]))
    finally:
        for p in Path(attempts_dir).glob("*"):
            p.unlink()
        os.rmdir(attempts_dir)
        if started:
            ray.shutdown()


# ---------------------------------------------------------------- test aids (jobs themselves)
def echo(**kwargs) -> dict:
    """A job that returns its arguments (for tests and for timing the executor itself)."""
    if "sleep" in kwargs:
        time.sleep(float(kwargs["sleep"]))
    return dict(kwargs)


def crash_first(target: str, kwargs: dict, marker_dir: str, crashes: int = 1) -> dict:
    """A job that dies hard (SIGKILL, like a segfaulting renderer) on its first `crashes`
    attempts, counted by files in `marker_dir`, then runs `target(**kwargs)`: how the tests
    check that a crashing job is retried and reported while the rest completes."""
    d = Path(marker_dir)
    d.mkdir(parents=True, exist_ok=True)
    if len(list(d.iterdir())) < crashes:
        (d / uuid.uuid4().hex).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    import importlib

    mod, fn = target.split(":")
    return getattr(importlib.import_module(mod), fn)(**kwargs)
