"""Shared fixtures: one AnnyBody (its first build on a machine takes a minute) and a tiny capture."""

import pytest


@pytest.fixture(scope="session")
def anny_body():
    from avh.body import load_body

    return load_body("anny")


TINY = dict(
    frames=6,
    seed=3,
    gt_res=64,
    atlas_res=512,
    triangles=20_000,
    segment_length=3,
    subdivision=1,
    broken_every=3,
)
"""A tiny synthetic capture: 6 frames, 2 topology segments, 2 broken frames."""


@pytest.fixture(scope="session")
def tiny_settings():
    """The tiny capture's settings, for tests that make it again."""
    return dict(TINY)


@pytest.fixture(scope="session")
def tiny_capture(tmp_path_factory, anny_body):
    from avh.synthetic.capture import SynthConfig, run

    out = tmp_path_factory.mktemp("capture") / "tiny"
    return out, run(SynthConfig(out=out, parallel=False, **TINY)).timings


@pytest.fixture(scope="session")
def dask_cluster():
    """The address of a Dask LocalCluster of 2 single-threaded worker processes (as --cluster local:2
    starts), shared by the tests that run stages on Dask."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        yield cluster.scheduler_address
