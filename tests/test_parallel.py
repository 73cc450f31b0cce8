import functools
import os
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import cv2
import pytest
import torch
from threadpoolctl import threadpool_info

from avh import parallel
from avh.errors import AvhError, OptionError
from avh.parallel import ExecutorConfig, map_frames

_state: dict = {}


def _init(offset):
    _state["offset"] = offset
    _state["pid"] = os.getpid()
    _state["inits"] = _state.get("inits", 0) + 1


def _work(frame):
    if frame == 13:
        raise ValueError("broken frame 13")
    return frame + _state["offset"], os.getpid(), _state["inits"]


def test_inline_runs_in_order_with_initializer():
    out = list(map_frames(_work, [3, 1, 2], 1, initializer=_init, initargs=(10,)))
    assert [(f, r[0]) for f, r in out] == [(3, 13), (1, 11), (2, 12)]
    assert {r[1] for _, r in out} == {os.getpid()}


def test_workers_run_in_other_processes_and_cover_every_frame():
    out = dict(map_frames(_work, range(6), ExecutorConfig(workers=2), initializer=_init, initargs=(100,)))
    assert {f: r[0] for f, r in out.items()} == {f: f + 100 for f in range(6)}
    assert os.getpid() not in {r[1] for r in out.values()}


def test_a_session_keeps_the_local_workers_of_one_initializer_for_every_map():
    config = ExecutorConfig(workers=2)
    with parallel.session(config):
        first = dict(map_frames(_work, range(4), config, _init, (100,)))
        (pool,) = parallel._local_pools[repr(config)].values()
        again = dict(map_frames(_work, range(4), config, _init, (100,)))
        assert list(parallel._local_pools[repr(config)].values()) == [pool]  # kept, not made again
        workers = set(pool._processes)  # under load one worker may run all of a map's frames
        other = dict(map_frames(_work, range(4), config, _init, (200,)))
        assert len(parallel._local_pools[repr(config)]) == 1  # the first pool was shut down for it
    assert {r[0] for r in again.values()} == {100, 101, 102, 103}
    assert {r[0] for r in other.values()} == {200, 201, 202, 203}
    assert {r[1] for r in [*first.values(), *again.values()]} <= workers  # the same processes,
    assert {r[2] for r in again.values()} == {1}  # initialised once
    assert not {r[1] for r in other.values()} & workers  # other arguments: workers of their own
    assert not parallel._local_pools  # the session shut its pool down
    outside = dict(map_frames(_work, range(4), config, _init, (100,)))
    assert not {r[1] for r in outside.values()} & workers


def test_a_kept_pool_whose_worker_died_is_not_kept(tmp_path):
    config = ExecutorConfig(workers=2)
    log = tmp_path / "attempts"
    with parallel.session(config):
        assert dict(map_frames(functools.partial(_attempt, log), range(6, 10), config)) == {
            f: f for f in range(6, 10)
        }
        assert not parallel._local_pools[repr(config)]  # broken: shut down, the retry's pool was its own
        assert dict(map_frames(functools.partial(_attempt, log), [8, 9], config)) == {8: 8, 9: 9}


def test_an_exception_propagates():
    with pytest.raises(ValueError, match="broken frame 13"):
        list(map_frames(_work, [12, 13], ExecutorConfig(workers=2, retries=0), _init, (0,)))


def _threads(frame):
    blas = {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}
    return parallel.cpu_threads(), torch.get_num_threads(), blas, cv2.getNumThreads()


@pytest.fixture(params=["local", "dask"])
def workers(request) -> ExecutorConfig:
    """Two workers: local processes, or a Dask LocalCluster's."""
    if request.param == "local":
        return ExecutorConfig(workers=2)
    return ExecutorConfig(scheduler=request.getfixturevalue("dask_cluster"))


def test_inline_frames_compute_on_every_core():
    threads = dict(map_frames(_threads, [1], 1))[1]
    assert threads == (0, torch.get_num_threads(), threads[2], cv2.getNumThreads())  # 0: all cores


def test_a_worker_computes_on_one_thread(workers):
    for frame, threads in map_frames(_threads, [1, 2, 3], workers):
        assert threads == (1, 1, {1}, 1), frame


def _attempt(log: Path, frame, error: type[Exception] = ValueError):
    """Note an attempt at ``frame`` in ``log``; frame 13 raises ``error``, frame 7 kills its worker at
    its first attempt."""
    attempts = log.read_text().split() if log.exists() else []
    with log.open("a") as out:
        out.write(f"{frame}\n")
    if frame == 13:
        raise error(f"broken frame {frame}")
    if frame == 7 and str(frame) not in attempts:
        os._exit(1)
    return frame


def test_frames_of_a_dead_local_worker_run_again_in_a_fresh_pool(tmp_path):
    log = tmp_path / "attempts"
    out = dict(map_frames(functools.partial(_attempt, log), range(6, 10), ExecutorConfig(workers=2)))
    assert out == {f: f for f in range(6, 10)}
    assert log.read_text().split().count("7") == 2  # died once, then finished


def test_a_dead_local_worker_without_retries_fails_the_stage(tmp_path):
    with pytest.raises(BrokenProcessPool):
        list(map_frames(functools.partial(_attempt, tmp_path / "log"), [6, 7], ExecutorConfig(2, retries=0)))


def test_a_frame_that_raises_runs_again_but_bad_input_does_not(tmp_path, workers):
    for error, attempts in ((ValueError, 1 + workers.retries), (AvhError, 1)):
        log = tmp_path / error.__name__
        with pytest.raises(error, match="broken frame 13"):
            list(map_frames(functools.partial(_attempt, log, error=error), [12, 13], workers))
        assert log.read_text().split().count("13") == attempts, error


@pytest.mark.parametrize(
    "values, field",
    [
        ({"workers": 0}, "workers"),
        ({"retries": -1}, "retries"),
        ({"scheduler": "localhost"}, "scheduler"),
        ({"scheduler": "tcp://host:99999"}, "scheduler"),
        ({"scheduler": "http://host:8786"}, "scheduler"),
        ({"cluster": "local:0"}, "cluster"),
        ({"cluster": "local"}, "cluster"),
        ({"cluster": "slurm:4"}, "cluster"),
        ({"cluster": "local:2", "scheduler": "tcp://host:8786"}, "cluster"),
    ],
)
def test_executor_config_refuses_bad_values(values, field):
    with pytest.raises(OptionError) as caught:
        ExecutorConfig(**values)
    assert caught.value.field == field


def test_executor_config_takes_addresses_and_local_clusters():
    assert ExecutorConfig(scheduler="tcp://10.0.0.5:8786").dask
    assert ExecutorConfig(scheduler="node-3.cluster:8786").dask
    assert ExecutorConfig(cluster="local:2").dask
    assert ExecutorConfig(workers=4).serial is False and ExecutorConfig().serial


def test_a_local_cluster_runs_every_frame_initialising_each_worker_once(dask_cluster):
    pytest.importorskip("distributed")
    config = ExecutorConfig(scheduler=dask_cluster)
    out = dict(map_frames(_work, range(8), config, initializer=_init, initargs=(100,)))
    assert {f: r[0] for f, r in out.items()} == {f: f + 100 for f in range(8)}
    assert os.getpid() not in {r[1] for r in out.values()}
    assert {r[2] for r in out.values()} == {1}  # one initialisation per worker process, not per frame
    again = dict(map_frames(_work, range(4), config, initializer=_init, initargs=(7,)))  # other settings
    assert {f: r[0] for f, r in again.items()} == {f: f + 7 for f in range(4)}


def test_an_exception_propagates_from_dask(dask_cluster):
    with pytest.raises(ValueError, match="broken frame 13"):
        list(map_frames(_work, [12, 13], ExecutorConfig(scheduler=dask_cluster, retries=0), _init, (0,)))


def test_dask_options_without_dask_installed_say_how_to_install_it(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a)
    )
    with pytest.raises(OptionError, match=r"cluster: needs Dask distributed, .*pip install 'avh\[cluster\]'"):
        ExecutorConfig(cluster="local:2")
    assert ExecutorConfig(workers=2).serial is False  # local processes need nothing more


def test_a_scheduler_that_does_not_answer_is_one_error(monkeypatch):
    pytest.importorskip("distributed")
    import socket

    from avh import parallel
    from avh.errors import AvhError

    with socket.socket() as free:  # a port nothing listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT", "1s")
    address = f"tcp://127.0.0.1:{port}"
    with pytest.raises(AvhError, match=f"--scheduler {address}: no Dask scheduler answers"):
        list(map_frames(_work, [1, 2], ExecutorConfig(scheduler=address), _init, (0,)))
