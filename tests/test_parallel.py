import os

import pytest

from avh.parallel import map_frames

_state: dict = {}


def _init(offset):
    _state["offset"] = offset
    _state["pid"] = os.getpid()


def _work(frame):
    if frame == 13:
        raise ValueError("broken frame 13")
    return frame + _state["offset"], os.getpid()


def test_inline_runs_in_order_with_initializer():
    out = list(map_frames(_work, [3, 1, 2], workers=1, initializer=_init, initargs=(10,)))
    assert [(f, r[0]) for f, r in out] == [(3, 13), (1, 11), (2, 12)]
    assert {r[1] for _, r in out} == {os.getpid()}


def test_workers_run_in_other_processes_and_cover_every_frame():
    out = dict(map_frames(_work, range(6), workers=2, initializer=_init, initargs=(100,)))
    assert {f: r[0] for f, r in out.items()} == {f: f + 100 for f in range(6)}
    assert os.getpid() not in {r[1] for r in out.values()}


def test_an_exception_propagates():
    with pytest.raises(ValueError, match="broken frame 13"):
        list(map_frames(_work, [12, 13], workers=2, initializer=_init, initargs=(0,)))
