"""Which engine runs a stage's per-trial work: joblib's local process pool or a Dask cluster.

Every stage that parallelises over trials (simulate, ingest, segment, fit) writes its
``joblib.Parallel`` calls without a backend and runs them inside `parallel_backend`, which picks
the engine from the shared ``compute`` params section (`pipeline.core.params.ComputeParams`):

- ``backend: local`` — joblib's ``loky`` process pool with the stage's own ``n_jobs``;
- ``backend: dask`` — joblib's Dask backend on a `distributed.Client`: connected to
  ``scheduler_address`` (a cluster someone else runs), or, with ``scheduler_address: null``, to a
  `distributed.LocalCluster` of ``n_workers`` processes bound to 127.0.0.1 that this block starts
  and stops (its dashboard off unless ``dashboard: true``, and then on 127.0.0.1 only).

joblib returns results in submission order on either engine and the per-trial work is seeded by
the trial, so the outputs are byte-identical (``tests/core/test_compute.py`` runs a stage both
ways). Workers read and write the data folders themselves: on a real cluster they must see the
repository at the same absolute path (a shared filesystem) and have this project installed;
stages hand them absolute paths (`worker_path`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import joblib

from pipeline.core.errors import ComputeBackendError
from pipeline.core.params import ComputeParams

log = logging.getLogger("pipeline.compute")

LOOPBACK = "127.0.0.1"


def worker_path(path: Path | str) -> Path:
    """`path` made absolute against this process's working directory, for a worker to use.

    A Dask worker on another host (or started elsewhere) has its own working directory; an
    absolute path names the same file wherever the shared filesystem is mounted alike.
    """
    return Path(path).resolve()


@contextmanager
def parallel_backend(compute: ComputeParams, n_jobs: int) -> Iterator[str]:
    """Run the ``joblib.Parallel`` calls inside the block on the configured engine.

    Parameters
    ----------
    compute : the ``compute`` params section
    n_jobs : the stage's own worker count, used by the local backend (1 runs in this process)

    Yields
    ------
    A one-line description of the engine, for the stage's log.
    """
    if compute.backend == "local":
        with joblib.parallel_config(backend="loky", n_jobs=n_jobs):
            yield f"local joblib, {n_jobs} process(es)"
        return
    with ExitStack() as stack:
        client, where = _dask_client(compute, stack)
        n = sum(client.nthreads().values())
        with joblib.parallel_config(backend="dask", n_jobs=-1):
            yield f"dask {where}, {len(client.nthreads())} worker(s), {n} thread(s)"


def _dask_client(compute: ComputeParams, stack: ExitStack):  # -> distributed.Client
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - distributed is a project dependency
        raise ComputeBackendError(f"compute.backend: dask needs `distributed`: {exc}") from None
    if compute.scheduler_address is not None:
        try:
            client = stack.enter_context(
                Client(compute.scheduler_address, timeout=f"{compute.connect_timeout_s}s"))
        except (OSError, TimeoutError) as exc:
            raise ComputeBackendError(
                f"compute.scheduler_address {compute.scheduler_address}: cannot connect: {exc}"
            ) from None
        return client, f"scheduler {compute.scheduler_address}"
    cluster = stack.enter_context(
        LocalCluster(
            n_workers=compute.n_workers,
            threads_per_worker=compute.threads_per_worker,
            processes=True,
            host=LOOPBACK,
            dashboard_address=f"{LOOPBACK}:0" if compute.dashboard else None,
            # The scheduler's HTTP endpoints (health, metrics) also on loopback, a free port.
            scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"},
            silence_logs=logging.WARNING,
        )
    )
    client = stack.enter_context(Client(cluster))
    if compute.dashboard:
        log.info("dask dashboard: %s", client.dashboard_link)
    return client, f"LocalCluster on {LOOPBACK} ({cluster.scheduler_address})"
