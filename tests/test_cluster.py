"""The per-frame stages on a Dask cluster write what they write serially, byte for byte, and a worker
killed in the middle of a frame loses no frame (issue 14)."""

import functools
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from avh.bake import stage as bake_stage
from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig, FrameBaker, write_summary
from avh.capture.fits import fit_source
from avh.cli import app
from avh.fit.refine import FitConfig
from avh.fit.stage import FitStageConfig
from avh.fit.stage import run as fit
from avh.model.truth import novel_dataset
from avh.parallel import ExecutorConfig, map_frames
from avh.storage import TEMP_NAME
from avh.synthetic.capture import SynthConfig
from avh.synthetic.capture import run as synth

pytest.importorskip("distributed")

TIMINGS = {"seconds", "mean_seconds", "timings"}
"""Record fields that hold how long something took: the only thing allowed to differ."""


def files(root: Path) -> dict[str, Path]:
    """Every file under ``root`` by its relative path, atomic writes' orphan temp files left out."""
    return {
        str(p.relative_to(root)): p
        for p in sorted(root.rglob("*"))
        if p.is_file() and not TEMP_NAME.fullmatch(p.name)
    }


def without_timings(value, left_out: frozenset[str] = frozenset()):
    if isinstance(value, dict):
        return {k: without_timings(v, left_out) for k, v in value.items() if k not in TIMINGS | left_out}
    return value


def assert_same_files(
    serial: Path, cluster: Path, records: tuple[str, ...] = (), left_out: frozenset[str] = frozenset()
) -> None:
    """The two folders hold the same files with the same bytes; the JSON files named ``records`` (per
    frame: stats) the same but for their timings, the keys ``left_out`` and the folder's own name."""
    ours, theirs = files(serial), files(cluster)
    assert list(ours) == list(theirs)
    for name, path in ours.items():
        if path.name in records:
            text = theirs[name].read_text().replace(str(cluster), str(serial))
            ours_record, theirs_record = json.loads(path.read_text()), json.loads(text)
            assert without_timings(ours_record, left_out) == without_timings(theirs_record, left_out), name
        else:
            assert path.read_bytes() == theirs[name].read_bytes(), name


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory, tiny_settings, anny_body):
    """The tiny capture made serially and on a LocalCluster of 2 workers started by the stage."""
    root = tmp_path_factory.mktemp("cluster")
    settings = dict(tiny_settings, contact_sheet=False)
    synth(SynthConfig(out=root / "serial", **settings))
    synth(SynthConfig(out=root / "cluster", executor=ExecutorConfig(cluster="local:2"), **settings))
    return root


def test_capture_synth_on_a_cluster_writes_the_serial_capture(small_capture):
    assert_same_files(small_capture / "serial", small_capture / "cluster")


def test_fit_on_a_cluster_writes_the_serial_fits(small_capture, dask_cluster, tmp_path):
    capture = small_capture / "serial"
    config = FitConfig(shape_frames=1, rounds=1, iterations=10, scan_samples=1000)
    results = {}
    for name, executor in (("serial", ExecutorConfig()), ("cluster", ExecutorConfig(scheduler=dask_cluster))):
        stage = FitStageConfig(capture, tmp_path / name, frames=[1, 4], fit=config, executor=executor)
        results[name] = without_timings(asdict(fit(stage)))
    assert results["serial"] == results["cluster"]
    assert_same_files(
        tmp_path / "serial",
        tmp_path / "cluster",
        records=("fit.json", "shape.json", *[f"00000{f}.json" for f in range(6)]),
    )


def test_bake_on_a_cluster_writes_the_serial_maps(small_capture, dask_cluster, tmp_path):
    capture = small_capture / "serial"
    results = {}
    for name, executor in (("serial", ExecutorConfig()), ("cluster", ExecutorConfig(scheduler=dask_cluster))):
        stage = BakeStageConfig(
            capture, tmp_path / name, [2, 3, 5], bake=BakeConfig(resolution=64), executor=executor
        )
        results[name] = without_timings(asdict(bake_stage.run(stage)))
    assert results["serial"] == results["cluster"]
    assert results["serial"]["failed"]  # a broken frame fails on both, for the same reason
    assert_same_files(tmp_path / "serial", tmp_path / "cluster", records=("stats.json", "bake.json"))


def test_bake_on_demand_on_a_cluster_writes_the_serial_dataset(small_capture, dask_cluster, tmp_path):
    """``avh bake --frames selected --scheduler``: the selection's bakes, and the dataset, as serially."""
    capture = small_capture / "serial"
    common = ["bake", capture, "--frames", "selected", "--res", 32, "--train", 2, "--val", 1, "--gap", 0]
    for name, more in (("serial", []), ("cluster", ["--scheduler", dask_cluster])):
        result = CliRunner().invoke(app, [str(a) for a in [*common, "--out", tmp_path / name, *more]])
        assert result.exit_code == 0, result.output
        assert "\n  held still: " in result.output  # the training poses' sides (avh.model.sides)
    records = ("stats.json", "bake.json", "dataset.json", "settings.json")
    assert_same_files(tmp_path / "serial", tmp_path / "cluster", records)
    assert (tmp_path / "cluster" / "dataset.json").is_file()


def test_the_aligned_bake_on_a_cluster_is_the_serial_one(small_capture, dask_cluster, tmp_path):
    """``avh bake --align pose --scheduler``: both bakes and the alignment's rounds on the cluster."""
    capture = small_capture / "serial"
    common = ["bake", capture, "--frames", "0,1,2", "--res", 32, "--align", "pose", "--align-texels", 300]
    for name, more in (("serial", []), ("cluster", ["--scheduler", dask_cluster])):
        result = CliRunner().invoke(app, [str(a) for a in [*common, "--out", tmp_path / name, *more]])
        assert result.exit_code == 0, result.output
    records = ("stats.json", "bake.json", "settings.json")
    # a frame's inputs digest the folder of its fits, each bake's own aligned_fits
    assert_same_files(tmp_path / "serial", tmp_path / "cluster", records, frozenset({"inputs"}))
    assert (tmp_path / "cluster" / "aligned_fits" / "align.json").is_file()


def test_novel_pose_truth_on_a_cluster_is_the_serial_truth(small_capture, dask_cluster):
    capture = small_capture / "serial"
    serial, seed = novel_dataset(capture, 3, 32)
    cluster, again = novel_dataset(capture, 3, 32, executor=ExecutorConfig(scheduler=dask_cluster))
    assert seed == again
    for name in ("pose", "texture", "displacement", "valid"):
        assert np.array_equal(getattr(serial, name), getattr(cluster, name)), name


DIE_AT = 2
"""The frame whose first attempt kills its worker."""


def bake_or_die(marker: Path, frame: int):
    """The bake's worker function, but the first attempt at frame ``DIE_AT`` (no ``marker`` file yet)
    kills the worker process in the middle of writing the frame's maps: at the rename of its first
    finished file."""
    if frame == DIE_AT and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.replace = lambda *args: os._exit(1)  # the worker dies here
    return bake_stage._bake_in_worker(frame)


@pytest.fixture(params=["dask", "local"])
def two_workers(request) -> ExecutorConfig:
    """Two workers that outlive a death: a Dask cluster's (the nanny starts a worker again) or local
    processes (a fresh pool runs the frames that did not finish)."""
    if request.param == "local":
        return ExecutorConfig(workers=2)
    return ExecutorConfig(scheduler=request.getfixturevalue("dask_cluster"))


def test_a_worker_killed_mid_frame_loses_no_frame(small_capture, two_workers, tmp_path):
    capture = small_capture / "serial"
    marker = tmp_path / "died"
    config = BakeConfig(resolution=64)
    serial = bake_stage.run(BakeStageConfig(capture, tmp_path / "serial", frames=[1, 2, 3], bake=config))
    out = tmp_path / "cluster"
    out.mkdir()
    fits = fit_source(capture, "provided")
    baker = FrameBaker(capture, out, config, fits)
    args = (capture, out, config, fits, False)
    die = functools.partial(bake_or_die, marker)
    stats = dict(map_frames(die, [1, 2, 3], two_workers, bake_stage.init_worker, args))
    assert marker.exists()  # a worker died
    assert int(marker.read_text()) != os.getpid()
    result = write_summary(baker, {f: stats[f] for f in [1, 2, 3]})
    assert without_timings(asdict(result)) == without_timings(asdict(serial))
    orphans = [p for p in out.rglob("*") if TEMP_NAME.fullmatch(p.name)]
    assert orphans  # what the dead worker was writing stayed under a temporary name ...
    assert_same_files(
        tmp_path / "serial" / "frames", out / "frames", records=("stats.json",)
    )  # ... no final one
