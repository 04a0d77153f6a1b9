"""Where independent jobs run: processes on this machine (``local``) or a dask.distributed cluster
(``dask``). One place for screen, evaluate, worst-case and table.

A job is a module-level function and one picklable argument; results come back in job order
(``Engine.map``) or as they complete, with their job's index (``Engine.as_completed``).
``local`` with one worker runs the jobs in this process (no pickling; the same results).
``dask`` starts a LocalCluster of ``workers`` processes on the loopback interface (one thread each:
the work is numpy and Python, threads would share one GIL), or with ``scheduler`` uses the cluster
behind that address (a lab's: its workers need this package installed). dask and distributed are
optional: imported only for ``dask``.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator

from .core.spec import ParameterError

ENGINES = ("local", "dask")


def add_arguments(parser) -> None:
    """The engine options every command that fans out work takes."""
    parser.add_argument("--engine", choices=ENGINES, default="local",
                        help="local: processes on this machine (default); dask: a dask.distributed cluster")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), metavar="N",
                        help=f"processes (local) or LocalCluster workers (dask); default the cores ({os.cpu_count()})")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="with --engine dask: an existing scheduler (tcp://host:8786) instead of a LocalCluster")


def from_args(args) -> Engine:
    return Engine(args.engine, args.workers, args.scheduler)


def process_pool(workers: int, preload: tuple[str, ...] = ()):
    """Worker processes forked from a clean server process ("forkserver"), never from the caller:
    a caller with threads running (rclpy's DDS threads, in tests or a node) would hand each
    forked worker locks and objects in an undefined state (seen: a worker segfaulting in its
    garbage collector after an in-process rclpy test).

    The server imports ``preload`` (module names) once, before it forks any worker, so workers
    start with them imported instead of each paying the imports (numpy, the detector: ~0.4 s of
    CPU a worker). It applies when this process first starts its server; a server already
    running keeps its own list (then the workers import what they need, with the same results).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    context = multiprocessing.get_context("forkserver")
    if preload:
        context.set_forkserver_preload(list(preload))
    return ProcessPoolExecutor(max_workers=workers, mp_context=context)


class Engine:
    """A pool of workers for the time of a ``with`` block."""

    def __init__(self, kind: str = "local", workers: int | None = None, scheduler: str | None = None):
        if kind not in ENGINES:
            raise ParameterError(f"--engine {kind}: one of {', '.join(ENGINES)}")
        workers = os.cpu_count() if workers is None else workers
        if workers < 1:
            raise ParameterError(f"--workers {workers}: needs at least 1")
        if scheduler and kind != "dask":
            raise ParameterError(f"--scheduler {scheduler}: only with --engine dask")
        self.kind, self.workers, self.scheduler = kind, workers, scheduler
        self._pool = self._client = self._cluster = None
        self._open = False

    def __enter__(self) -> Engine:
        if self.kind == "dask":
            try:
                from distributed import Client, LocalCluster
            except ImportError:
                raise ParameterError("--engine dask: needs the dask and distributed packages "
                                     "(pip install dask distributed)") from None
            if self.scheduler:
                try:
                    self._client = Client(self.scheduler, timeout="10s")
                except OSError as exc:
                    raise ParameterError(f"--scheduler {self.scheduler}: cannot connect ({exc})") from None
            else:
                import dask

                # The workers' statistical profiler samples the running task's stack every 10 ms,
                # in a thread that takes the GIL from it: a cost to every job, for a dashboard not shown.
                # The nanny spawns each worker with MALLOC_TRIM_THRESHOLD_=65536 (freed memory back to
                # the OS at once, for its memory accounting); setting it also fixes glibc's mmap threshold
                # at 128 KiB, so every larger array is mmap'ed and unmapped afresh, a page fault per 4 KiB:
                # 0.2-0.7 M faults and 0.6-2 s of system CPU per 10-min recording (issue 16). Unset, the
                # workers have glibc's defaults, as the local engine's; dask's other variables stay.
                with dask.config.set({"distributed.worker.profile.enabled": False,
                                      "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                    self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                 host="127.0.0.1", dashboard_address=None)
                self._client = Client(self._cluster)
        self._open = True
        return self

    def _local(self, fn: Callable):
        """The local pool, started at the first jobs so that its workers fork with ``fn``'s module imported."""
        if self._pool is None and self._open and self.workers > 1:
            self._pool = process_pool(self.workers, preload=(fn.__module__,))
        return self._pool

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        for part in (self._client, self._cluster):
            if part is not None:
                part.close()
        self._pool = self._client = self._cluster = None
        self._open = False

    def map(self, fn: Callable, jobs: Iterable) -> Iterator:  # noqa: A003 (the executors' own name)
        """``fn(job)`` of every job, in job order."""
        jobs = list(jobs)
        if self._client is not None:
            futures = self._client.map(fn, jobs, pure=False)
            for future in futures:
                yield future.result()
                future.release()
        elif self._local(fn) is not None:
            yield from self._pool.map(fn, jobs)
        else:
            yield from map(fn, jobs)

    def as_completed(self, fn: Callable, jobs: Iterable) -> Iterator[tuple[int, object]]:
        """(index of the job, ``fn(job)``) as each finishes: a consumer can keep every result
        as soon as it exists.
        """
        jobs = list(jobs)
        if self._client is not None:
            from distributed import as_completed
            futures = self._client.map(fn, jobs, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                yield index[future.key], future.result()
                future.release()
        elif self._local(fn) is not None:
            from concurrent.futures import as_completed
            futures = {self._pool.submit(fn, job): i for i, job in enumerate(jobs)}
            for future in as_completed(futures):
                yield futures.pop(future), future.result()
        else:
            yield from enumerate(map(fn, jobs))
