"""Map a per-frame stage over frames: inline, in local worker processes, or on a Dask cluster.

:class:`ExecutorConfig` picks where (every per-frame stage has one): ``workers`` local processes (the
default, one: inline), the workers of a running Dask scheduler (``scheduler``), or a Dask
``LocalCluster`` that the stage starts and stops (``cluster='local:N'``). :func:`map_frames` is the one
interface either way.

Local workers are started with ``spawn`` (torch, OpenMP and Open3D do not survive ``fork`` reliably).
Each worker runs ``initializer(*initargs)`` once, to build what every frame shares (the body model, its
texel map), and keeps it in module state; ``fn`` then only receives the frame. On Dask every frame
carries the initializer and its (small) arguments, and a worker process runs the initializer before its
first frame of a stage and again only when a frame of a stage with other arguments comes (a cache keyed
by their digest), so a worker that serves several stages in turn stays right; a worker must run one
frame at a time (``dask worker --nthreads 1``). A frame whose worker dies (or
whose function raises) is run again on another worker, up to ``retries`` times; the stages write their
files atomically, so a killed frame leaves no partial file under a final name.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import logging
import multiprocessing
import pickle
import re
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, TypeVar

import torch

from avh import checks
from avh.errors import AvhError, OptionError

T = TypeVar("T")
R = TypeVar("R")

SCHEDULER = re.compile(r"(?:(?:tcp|tls|ucx)://)?(?:\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):(\d{1,5})")
"""A Dask scheduler's address: ``[PROTOCOL://]HOST:PORT``."""
LOCAL_CLUSTER = re.compile(r"local:(\d+)")
INSTALL = "pip install 'avh[cluster]'"
CONNECT_TIMEOUT = "20s"
"""How long a stage waits for the scheduler of ``--scheduler`` to answer."""


@dataclass
class ExecutorConfig:
    """Where a per-frame stage runs its frames."""

    workers: int = 1
    """Frames run in parallel in local processes (without --scheduler or --cluster)."""
    scheduler: str | None = None
    """Address of a running Dask scheduler (tcp://HOST:PORT): run the frames on its workers."""
    cluster: str | None = None
    """'local:N': start a Dask LocalCluster of N single-threaded worker processes for the stage."""
    retries: int = 2
    """Dask: times a frame is run again after its worker died or it raised."""

    def __post_init__(self) -> None:
        checks.at_least(self, 1, "workers")
        checks.at_least(self, 0, "retries")
        if self.scheduler is not None:
            address = SCHEDULER.fullmatch(self.scheduler)
            if address is None or not 0 < int(address[1]) < 65536:
                raise OptionError(
                    "scheduler", f"must be an address like tcp://HOST:8786, got {self.scheduler!r}"
                )
        if self.cluster is not None:
            match = LOCAL_CLUSTER.fullmatch(self.cluster)
            if match is None or int(match[1]) < 1:
                raise OptionError("cluster", f"must be 'local:N' with N at least 1, got {self.cluster!r}")
            if self.scheduler is not None:
                raise OptionError("cluster", "give a scheduler or a local cluster, not both")
        if self.dask and importlib.util.find_spec("distributed") is None:
            field = "scheduler" if self.scheduler is not None else "cluster"
            raise OptionError(field, f"needs Dask distributed, which is not installed: {INSTALL}")

    @property
    def dask(self) -> bool:
        """Whether the frames run on Dask."""
        return self.scheduler is not None or self.cluster is not None

    @property
    def serial(self) -> bool:
        """Whether the frames run inline, one after the other."""
        return not self.dask and self.workers <= 1


def map_frames(
    fn: Callable[[T], R],
    frames: Iterable[T],
    executor: ExecutorConfig | int = 1,
    initializer: Callable[..., Any] | None = None,
    initargs: tuple = (),
    inline: Callable[[T], R] | None = None,
) -> Iterator[tuple[T, R]]:
    """Yield ``(frame, fn(frame))`` as frames finish (in order when they run inline).

    ``executor``: where (an int: that many local processes). ``fn`` and ``initializer`` must be
    importable module-level functions unless the frames run inline; inline (one local worker, or one
    frame) ``inline(frame)`` runs instead of ``fn`` when given: the caller's own, already initialised
    state. An exception in ``fn`` propagates (on Dask after its retries); stages that must go on past a
    broken frame catch it inside ``fn``.
    """
    config = executor if isinstance(executor, ExecutorConfig) else ExecutorConfig(workers=executor)
    frames = list(frames)
    if config.dask and frames:
        yield from _map_dask(config, fn, frames, initializer, initargs)
    elif config.workers <= 1 or len(frames) <= 1:
        if inline is None and initializer is not None:
            initializer(*initargs)
        for frame in frames:
            yield frame, (inline or fn)(frame)
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(config.workers, len(frames)),
            mp_context=context,
            initializer=initializer,
            initargs=initargs,
        ) as pool:
            futures = {pool.submit(fn, frame): frame for frame in frames}
            for future in as_completed(futures):
                yield futures[future], future.result()


_clients: dict[str, Any] = {}
"""The Dask clients that :func:`session` keeps open, by the executor they serve."""


@contextlib.contextmanager
def session(config: ExecutorConfig) -> Iterator[None]:
    """Keep ``config``'s Dask client (and the cluster of ``cluster``) open inside the block, for a stage
    that maps frames several times (bake on demand); nothing to do for local processes."""
    name = repr(config)
    if not config.dask or name in _clients:
        yield
        return
    with _client(config) as client:
        _clients[name] = client
        try:
            yield
        finally:
            del _clients[name]


@contextlib.contextmanager
def _client(config: ExecutorConfig) -> Iterator[Any]:
    """A Dask client of ``config``'s scheduler, or of a ``LocalCluster`` it starts (and stops)."""
    import dask
    import distributed

    if config.cluster is not None:
        workers = int(config.cluster.split(":")[1])
        with dask.config.set({"distributed.scheduler.allowed-failures": config.retries}):
            cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
        with cluster, distributed.Client(cluster) as client:
            yield client
        return
    try:
        client = distributed.Client(config.scheduler, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as exc:
        raise AvhError(f"--scheduler {config.scheduler}: no Dask scheduler answers ({exc})") from None
    with client:
        yield client


def _map_dask(
    config: ExecutorConfig,
    fn: Callable[[T], R],
    frames: list[T],
    initializer: Callable[..., Any] | None,
    initargs: tuple,
) -> Iterator[tuple[T, R]]:
    import distributed

    with session(config):
        client = _clients[repr(config)]
        setup = (initializer, initargs)  # small: paths and settings; each worker builds the rest
        key = hashlib.sha256(pickle.dumps(setup)).hexdigest()[:20]
        task = functools.partial(_run_on_worker, fn, key, setup)
        futures = client.map(task, frames, pure=False, retries=config.retries)
        index = {future.key: i for i, future in enumerate(futures)}
        try:
            for future, result in distributed.as_completed(futures, with_results=True):
                yield frames[index[future.key]], result
        finally:
            client.cancel(futures)


_prepared: dict[str, str] = {}
_prepare_lock = threading.Lock()


def _run_on_worker(fn: Callable[[T], R], key: str, setup: tuple, frame: T) -> R:
    """Run ``fn(frame)`` on a Dask worker, after the stage's initializer if this worker process has not
    run it with these arguments (the last stage it served) yet."""
    with _prepare_lock:
        if _prepared.get("key") != key:
            torch.set_num_threads(1)
            initializer, initargs = setup
            if initializer is not None:
                initializer(*initargs)
            _prepared["key"] = key
    return fn(frame)


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run torch on one thread inside the block, for small tensors: on the shared 2-core dev machine two
    OpenMP threads made the registration's sparse products 18× slower (5.4 ms vs 0.3 ms) and a fit
    refinement 12× slower (25 s vs 2 s a frame)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
