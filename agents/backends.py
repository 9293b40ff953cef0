"""Where independent jobs run: this process, a pool of spawned worker processes, or Ray tasks (a local Ray or a
cluster). Generic over the job function; :mod:`benchmarks.closed_loop` runs its episodes and
:mod:`agents.data.collect` its collection episodes through these (see their docstrings for the command-line side:
``--workers``, ``--backend``, ``--address``).

Both runners yield results in completion order. The process pool stops within about a second on SIGINT or SIGTERM
(the results that finished but were not yielded yet are yielded first, then the workers are terminated and a
KeyboardInterrupt raised); workers whose main process was killed outright leave within a second; the Ray runner
retries a task whose worker died (``RAY_MAX_RETRIES`` times) and reports a task that failed for good as its
exception, never drops it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

RAY_MAX_RETRIES = 2  # a worker that dies mid-job (killed, out of memory) has its job run again


def _init_worker() -> None:
    import signal
    import threading

    import torch

    torch.set_num_threads(1)  # one core per worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle: it terminates us
    # a main process killed outright (SIGKILL, out of memory) cannot terminate us: we leave once it is gone, rather
    # than run on as orphans
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True, name="parent-watchdog").start()


def _exit_with_parent(parent: int, every: float = 1.0) -> None:
    import time

    while os.getppid() == parent:
        time.sleep(every)
    os._exit(1)


class _SigintFlag:
    """Records SIGINT and SIGTERM while a pool runs (then calls the handler that was in force, which for SIGINT
    raises KeyboardInterrupt; SIGTERM raises it too unless a handler of its own was installed), so that the waiting
    loop stops even if that KeyboardInterrupt was raised, and lost, inside other code: ``kill`` stops a run as Ctrl-C
    does, its workers terminated and its finished results kept (before, the main process died at once and its
    workers ran on as orphans). Restores the previous handlers when closed; a no-op outside the main thread."""

    def __init__(self):
        import signal

        self.raised = False
        self._previous: dict = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: signals are not ours to handle
                break

    def _handle(self, signum, frame):
        self.raised = True
        import signal

        previous = self._previous.get(signum)
        if callable(previous):
            previous(signum, frame)
        elif signum == signal.SIGTERM and previous == signal.SIG_DFL:  # terminate now: an interrupt instead, so
            raise KeyboardInterrupt(f"signal {signum}")  # that the pool is stopped first

    def close(self) -> None:
        import signal

        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}


def _stop_pool(pool) -> None:
    """Terminate a ProcessPoolExecutor's workers now (their running jobs are lost) and cancel what is queued."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def run_local(fn: Callable, jobs: Sequence, workers: int, extra: tuple = ()) -> Iterator[Any]:
    """Yield ``fn(job, *extra)`` for every job, in completion order: in this process when ``workers <= 1``,
    otherwise from ``workers`` spawned processes (one torch thread each; ``fn`` and its arguments must pickle).

    On KeyboardInterrupt (SIGINT) the results that finished but were not yielded yet are yielded first, then the
    workers are terminated (within a second, not after their jobs) and the interrupt is re-raised. Closing the
    generator terminates the workers too."""
    if workers <= 1:
        for job in jobs:
            yield fn(job, *extra)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker)
    interrupted = False
    sigint = _SigintFlag()  # a KeyboardInterrupt swallowed elsewhere (e.g. raised inside a __del__) still stops us
    try:
        futures = [pool.submit(fn, job, *extra) for job in jobs]
        unseen = set(futures)
        try:
            while unseen:
                finished_now, _ = wait(unseen, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in finished_now:
                    unseen.discard(fut)
                    yield fut.result()
                if sigint.raised:
                    raise KeyboardInterrupt
        except KeyboardInterrupt:
            interrupted = True
            finished = [f for f in futures if f in unseen and f.done() and not f.cancelled() and not f.exception()]
            _stop_pool(pool)
            for fut in finished:
                yield fut.result()
            raise
    except BaseException:  # an interrupt, or the consumer closing this generator: stop now
        interrupted = True
        raise
    finally:
        sigint.close()
        if interrupted:
            _stop_pool(pool)
        else:
            pool.shutdown(wait=True)


BACKENDS = ("local", "ray")


def check_backend_args(backend: str, address: str) -> None:
    """SystemExit, before any work, for a ``--backend`` / ``--address`` pair a runner cannot use (an unknown backend,
    an address without Ray, Ray not installed)."""
    if backend not in BACKENDS:
        raise SystemExit(f"unknown --backend {backend!r}; available: {', '.join(BACKENDS)}")
    if address and backend != "ray":
        raise SystemExit("--address needs --backend ray")
    if backend == "ray":
        import_ray()


def import_ray():
    """``ray``, or SystemExit with the install command."""
    try:
        import ray
    except ImportError as e:
        raise SystemExit('--backend ray needs Ray: pip install -e ".[ray]"  (or pip install "ray>=2.9")') from e
    return ray


def run_ray(task: Callable, jobs: Sequence, workers: int, address: str | None = None,
            extra: tuple = ()) -> Iterator[tuple[Any, Any]]:
    """Yield ``(job, task(job, *extra))`` for every job, in completion order, from one Ray task per job (one CPU
    each); a job whose task failed for good (its worker died more than ``RAY_MAX_RETRIES`` times) is yielded as
    ``(job, exception)``, never dropped.

    Without ``address`` a local Ray with ``workers`` CPUs is started (and shut down at the end); with ``address``
    ('auto' or host:port) the command connects to a running cluster. If Ray is already initialised in this process
    (e.g. by a test or a notebook) that instance is used and left running. The workers get this repository on their
    ``PYTHONPATH`` (they import benchmarks/, agents/, editwm_env/)."""
    ray = import_ray()
    if not jobs:
        return
    started = False
    if not ray.is_initialized():
        repo = str(Path(__file__).resolve().parents[1])
        path = os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH", "")) if p)
        kwargs = dict(include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": {"PYTHONPATH": path}})
        if address:
            ray.init(address=address, **kwargs)
        else:  # "local": a new Ray even where a `ray start` cluster runs on this machine (address=None would join it)
            # worker_niceness 0: Ray starts its workers at nice 15, where they get ~3 % of a core beside any other
            # process (a loaded 2-core machine ran the Ray tests 14x slower than an idle one); here the workers are
            # the run, sharing the cores with nothing of Ray's but its idle daemons
            ray.init(address="local", num_cpus=workers, _system_config={"worker_niceness": 0}, **kwargs)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES, retry_exceptions=False)(task)
        shared = [ray.put(x) for x in extra]  # stored once, not once per task
        pending = {remote.remote(job, *shared): job for job in jobs}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as e:  # the task's worker died on every try
                    result = e
                yield job, result
    finally:
        if started:
            ray.shutdown()
