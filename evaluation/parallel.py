"""Independent jobs on workers: serially here, on local processes, or on a ``dask.distributed`` cluster.

:class:`Runner` is the one fan-out of the project. ``experiment`` runs its
conditions on it; ``evaluate`` and ``trial`` (``--scheduler``) cut their
routes into chunks (:func:`chunk_slices`) and run each chunk on a worker
(:func:`evaluation.routes.evaluate.run_method`,
:func:`evaluation.dense.run.localise_all`), with the same results as the
local run. Without a scheduler every job runs here, exactly as before.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from maps.errors import DataError

#: chunks per worker: small enough to balance uneven routes, large enough that shipping the task stays cheap
CHUNKS_PER_WORKER = 4


def chunk_slices(n: int, n_chunks: int) -> list[slice]:
    """``n`` items in ``n_chunks`` contiguous slices of near-equal size (fewer when ``n`` is small)."""
    n_chunks = max(1, min(int(n_chunks), n))
    edges = np.linspace(0, n, n_chunks + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def _init_worker() -> None:
    # One numba thread per process: the processes are the parallelism.
    import signal

    import numba

    numba.set_num_threads(1)
    # Ctrl-C is the parent's to handle (it stops the pool); SIGTERM from it ends a worker at once
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Runner:
    """Run jobs serially, on local processes, or on a Dask cluster.

    Parameters
    ----------
    workers
        Local processes (1 = in this process, which keeps per-method timings clean).
    scheduler
        Address of a ``dask.distributed`` scheduler (e.g. ``tcp://host:8786``), or a
        ``distributed.Client``; overrides ``workers``.
    """

    def __init__(self, workers: int = 1, scheduler: Any = None, connect_timeout: float = 5.0) -> None:
        if workers < 1:
            raise DataError(f"--workers {workers}: expected >= 1")
        self.workers = workers
        self._client = None
        self._own_client = False
        if scheduler is not None:
            if isinstance(scheduler, str):
                try:
                    from distributed import Client
                except ImportError as exc:  # pragma: no cover - dependency of the project
                    raise DataError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from exc
                try:
                    self._client = Client(scheduler, timeout=connect_timeout)
                except (OSError, TimeoutError, ValueError) as exc:
                    raise DataError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from exc
                self._own_client = True
            else:
                self._client = scheduler

    @property
    def distributed(self) -> bool:
        """Whether jobs go to a Dask cluster."""
        return self._client is not None

    @property
    def n_workers(self) -> int:
        """How many jobs run at once: the cluster's worker threads, or the local processes."""
        if self._client is not None:
            return max(1, int(sum(self._client.nthreads().values())))
        return self.workers

    def share(self, obj: Any) -> Any:
        """``obj`` for the jobs' arguments: sent once to every worker of a cluster (a future), else itself."""
        if self._client is None:
            return obj
        return self._client.scatter(obj, broadcast=True, hash=False)

    def close(self) -> None:
        if self._client is not None and self._own_client:
            self._client.close()

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]], desc: str = "conditions") -> list[Any]:
        """``[fn(*job) for job in jobs]``, in order, with a progress bar."""
        results: list[Any] = [None] * len(jobs)
        with tqdm(total=len(jobs), desc=desc, unit="job") as bar:
            if self._client is not None:
                from distributed import as_completed

                futures = {self._client.submit(fn, *job, pure=False): i for i, job in enumerate(jobs)}
                for fut in as_completed(list(futures)):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
            elif self.workers == 1 or len(jobs) == 1:
                for i, job in enumerate(jobs):
                    results[i] = fn(*job)
                    bar.update(1)
            else:
                from concurrent.futures import ProcessPoolExecutor
                from concurrent.futures import as_completed as cf_completed

                pool = ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), initializer=_init_worker)
                try:
                    futs = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
                    for fut in cf_completed(futs):
                        results[futs[fut]] = fut.result()
                        bar.update(1)
                except BaseException:
                    _stop_pool(pool)  # Ctrl-C or a failed job: do not wait for the remaining jobs
                    raise
                pool.shutdown()
        return results


def _stop_pool(pool: Any) -> None:
    """Cancel the queued jobs of a ``ProcessPoolExecutor`` and end its workers now."""
    processes = list(getattr(pool, "_processes", {}).values())  # private, but the only handle on the workers
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(timeout=5)
