import os

import pytest

from avh.errors import OptionError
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


def test_an_exception_propagates():
    with pytest.raises(ValueError, match="broken frame 13"):
        list(map_frames(_work, [12, 13], 2, initializer=_init, initargs=(0,)))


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
