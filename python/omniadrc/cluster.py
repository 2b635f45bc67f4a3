"""Simulation batches on Dask (``dask.distributed``): a local cluster on this machine's cores,
or the cluster whose scheduler is at a given address.

A task is a list of complete scenario dicts (seed included: ``run.seed`` travels with the
task), evaluated by the native simulator on whichever worker takes it; its result is the list
of metrics dicts. Results do not depend on where a task ran: the simulator is deterministic
given the scenario, and the scenario carries everything, the seed included.

``dask`` and ``distributed`` are optional dependencies (``pip install 'omniadrc[dask]'``; the
Makefile's venv has them). Without them :func:`open_client` raises ``ValueError`` with the
install line.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["open_client", "evaluate", "run_batches"]


def evaluate(scenarios: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The metrics dicts of ``scenarios`` (the worker side of a task). Runs them one after
    the other in this process (one core: the cluster supplies the parallelism)."""
    from omniadrc import _native

    return [_native.simulate_batch([s], True)[0] for s in scenarios]


@contextlib.contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: connected to ``scheduler`` (``tcp://host:8786``) when given,
    else to a ``LocalCluster`` of ``workers`` single-threaded worker processes (default: the
    machine's cores), closed on exit."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError(
            "Dask is not installed: pip install 'omniadrc[dask]' (dask and distributed)"
        ) from None
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
        silence_logs=40,
    )
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def run_batches(
    client: Any,
    batches: Sequence[Sequence[dict[str, Any]]],
    progress: Callable[[int], None] | None = None,
) -> list[list[dict[str, Any]]]:
    """Submits one task per batch and returns the results in the batches' order;
    ``progress(1)`` is called as each task completes."""
    from distributed import as_completed

    futures = [client.submit(evaluate, list(b), pure=False) for b in batches]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[list[dict[str, Any]] | None] = [None] * len(futures)
    for future in as_completed(futures):
        results[index[future.key]] = future.result()
        if progress is not None:
            progress(1)
    return [r if r is not None else [] for r in results]
