"""Where ``polybot eval`` runs its trials: a local ``spawn`` pool, or Ray tasks.

Both are pools with ``imap_unordered``: the local one is
``multiprocessing``'s (no extra package), the Ray one is
``ray.util.multiprocessing.Pool`` over a Ray cluster (``pip install
'polybot[cluster]'``; imported only when asked for). A trial is one seeded
run, so the same trial gives the same summary on either. Ray tasks carry
several trials each (:func:`batch_size`), so that scheduling stays small
beside the work.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from contextlib import contextmanager
from collections.abc import Iterator
from typing import Any

from bus.errors import PolybotError

CLUSTERS = ("local", "ray")
BATCHES_PER_WORKER = 4   # enough batches to balance uneven trials, few enough to stay cheap


def batch_size(trials: int, workers: int) -> int:
    """Trials per Ray task: about four tasks per worker."""
    return max(1, math.ceil(trials / (max(workers, 1) * BATCHES_PER_WORKER)))


def require_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise PolybotError("--cluster ray needs Ray, which is not installed; "
                           "run `pip install 'polybot[cluster]'` (or drop --cluster ray)") from None
    return ray


@contextmanager
def trial_pool(cluster: str, jobs: int, address: str | None = None) -> Iterator[tuple[Any, int]]:
    """A pool and the chunk size to hand it, for ``jobs`` trials at once.

    ``address``: a running Ray cluster (``auto``, ``ray://HOST:PORT``); without it Ray
    starts an instance of this machine's ``jobs`` CPUs (or joins the one this
    process already started).
    """
    if cluster not in CLUSTERS:
        raise PolybotError(f"--cluster {cluster!r}: use one of {', '.join(CLUSTERS)}")
    if cluster == "local":
        if address is not None:
            raise PolybotError("--address is for --cluster ray; leave it out")
        # never fork a process that may hold a Zenoh session
        with mp.get_context("spawn").Pool(processes=jobs) as pool:
            yield pool, 1
        return
    ray = require_ray()
    from ray.util.multiprocessing import Pool

    started = False
    if not ray.is_initialized():
        try:
            if address is None:
                ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as err:
            raise PolybotError(f"--address {address}: no Ray cluster there ({err}); start one "
                               "with `ray start --head` (docs/hosts.md)") from None
        started = True
    try:
        pool = Pool(processes=jobs)
        try:
            yield pool, 0
        finally:
            pool.terminate()
    finally:
        if started:
            ray.shutdown()
