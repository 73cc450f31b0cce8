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
frame at a time (``dask worker --nthreads 1``). Every worker, local or Dask, computes on one thread
(:func:`single_threaded`): the frames are the parallelism; inline, a frame uses every core.

A frame whose worker dies, or whose function raises anything but an :class:`AvhError`, is run again, up
to ``retries`` times: on Dask on another worker, locally in a fresh pool of processes (a dead worker
breaks the pool) with every frame that did not finish. An :class:`AvhError` is bad input, which would
fail the same way again: it propagates at once. The stages write their files atomically, so a killed
frame leaves no partial file under a final name.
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

import cv2
import torch
from threadpoolctl import threadpool_limits

from avh import checks
from avh.errors import AvhError, OptionError

log = logging.getLogger("avh.parallel")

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
    """Times a frame is run again after its worker died or it raised (not for bad input), with local
    workers or Dask (there, worker deaths: the scheduler's allowed-failures; set for --cluster)."""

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
    state. An exception in ``fn`` propagates (after its retries in workers; an :class:`AvhError` at
    once); stages that must go on past a broken frame catch it inside ``fn``.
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
        yield from _map_local(config, fn, frames, initializer, initargs)


def _map_local(
    config: ExecutorConfig,
    fn: Callable[[T], R],
    frames: list[T],
    initializer: Callable[..., Any] | None,
    initargs: tuple,
) -> Iterator[tuple[T, R]]:
    """Run ``frames`` in local worker processes (the pool that :func:`session` keeps for this
    initializer and these arguments, if any); the frames that did not finish (their worker died, which
    breaks the pool, or ``fn`` raised anything but an :class:`AvhError`) run again in a fresh pool, up to
    ``config.retries`` times."""
    todo = list(range(len(frames)))
    kept = _local_pools.get(repr(config))
    key = hashlib.sha256(pickle.dumps((initializer, initargs))).hexdigest()
    for attempt in range(config.retries + 1):
        failed: dict[int, BaseException] = {}
        pools = kept if attempt == 0 else None  # a retry takes a fresh pool of its own
        if pools is not None and key in pools:
            pool = pools[key]
        else:
            pool = ProcessPoolExecutor(
                max_workers=config.workers if pools is not None else min(config.workers, len(todo)),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_local,
                initargs=(initializer, initargs),
            )
            if pools is not None:  # one kept pool at a time: the workers of a stage's last initializer
                for other in pools.values():
                    other.shutdown()
                pools.clear()
                pools[key] = pool
        finished = False
        try:
            futures = {pool.submit(fn, frames[i]): i for i in todo}
            for future in as_completed(futures):
                i = futures[future]
                try:
                    result = future.result()
                except AvhError:  # bad input: the same again would fail the same way
                    raise
                except Exception as exc:  # a dead worker (BrokenProcessPool) or a failed frame
                    failed[i] = exc
                    continue
                yield frames[i], result
            finished = not failed
        finally:
            if pools is None or not finished:  # a kept pool stays for the session's next map if all went well
                pool.shutdown(cancel_futures=True)
                if pools is not None:
                    del pools[key]
        if not failed:
            return
        todo = sorted(failed)
        if attempt < config.retries:
            log.warning("%d frame(s) did not finish (%s): running them again", len(todo), failed[todo[0]])
    raise failed[todo[0]]


def _init_local(initializer: Callable[..., Any] | None, initargs: tuple) -> None:
    """A local worker's start: one thread, then the stage's initializer."""
    single_threaded()
    if initializer is not None:
        initializer(*initargs)


_threads = 0
"""Threads that one computation of this process may use; 0: all cores (see :func:`single_threaded`)."""


def cpu_threads() -> int:
    """The threads a computation of this process may use: 1 in a worker of :func:`map_frames` (local or
    Dask), where the frames are the parallelism; 0 elsewhere (all cores: the inline path). The geometry
    engine reads it for Open3D, which takes it per call."""
    return _threads


def single_threaded() -> None:
    """Make this process a single-threaded frame worker: torch, BLAS and OpenMP (threadpoolctl), OpenCV,
    and the geometry engine (:func:`cpu_threads`). A lone worker otherwise took ~1.45 cores of this
    2-core machine (Open3D's ray casts on all cores, OpenBLAS on 2 threads), so 2 workers were not
    twice 1."""
    global _threads
    _threads = 1
    torch.set_num_threads(1)
    threadpool_limits(1)
    cv2.setNumThreads(1)


_clients: dict[str, Any] = {}
"""The Dask clients that :func:`session` keeps open, by the executor they serve."""
_local_pools: dict[str, dict[str, ProcessPoolExecutor]] = {}
"""The local worker pool that :func:`session` keeps, by the executor it serves, then by the digest of its
initializer and their arguments (one at a time: a map with other ones shuts it down, so that a stage
never holds two sets of workers)."""


@contextlib.contextmanager
def session(config: ExecutorConfig) -> Iterator[None]:
    """Keep ``config``'s workers inside the block, for a stage that maps frames several times (bake on
    demand, the alignment's rounds): its Dask client (and the cluster of ``cluster``), or its pool of
    local workers for the initializer and arguments of its last map, so that consecutive maps with the
    same ones start their workers and build what frames share once."""
    name = repr(config)
    if name in _clients or name in _local_pools or config.serial:
        yield
        return
    if not config.dask:
        _local_pools[name] = {}
        try:
            yield
        finally:
            for pool in _local_pools.pop(name).values():
                pool.shutdown()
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
                if isinstance(result, _Refused):
                    raise result.error
                yield frames[index[future.key]], result
        finally:
            client.cancel(futures)


@dataclass
class _Refused:
    """What a Dask worker returns for a frame that raised an :class:`AvhError` (bad input), so that Dask
    does not retry it: the command raises it."""

    error: AvhError


_prepared: dict[str, str] = {}
_prepare_lock = threading.Lock()


def _run_on_worker(fn: Callable[[T], R], key: str, setup: tuple, frame: T) -> R | _Refused:
    """Run ``fn(frame)`` on a Dask worker, after the stage's initializer if this worker process has not
    run it with these arguments (the last stage it served) yet."""
    try:
        with _prepare_lock:
            if _prepared.get("key") != key:
                single_threaded()
                initializer, initargs = setup
                if initializer is not None:
                    initializer(*initargs)
                _prepared["key"] = key
        return fn(frame)
    except AvhError as exc:
        return _Refused(exc)


@contextlib.contextmanager
def one_thread(blas: bool = False) -> Iterator[None]:
    """Run torch on one thread inside the block, for small tensors: on the shared 2-core dev machine two
    OpenMP threads made the registration's sparse products 18× slower (5.4 ms vs 0.3 ms) and a fit
    refinement 12× slower (25 s vs 2 s a frame). ``blas``: numpy's BLAS too, so that the block computes
    inline exactly as in a single-threaded worker (:func:`single_threaded`)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(1) if blas else contextlib.nullcontext():
            yield
    finally:
        torch.set_num_threads(threads)
