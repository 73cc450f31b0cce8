"""``avh animate --scheduler``: the avatars made on a Dask cluster are the serial ones, byte for byte."""

import json

import pytest
from typer.testing import CliRunner

from avh.cli import app

pytest.importorskip("distributed")


def test_animate_on_a_cluster_writes_the_serial_avatars(tmp_path, anny_run, tiny_capture, dask_cluster):
    capture, _ = tiny_capture
    common = ["animate", anny_run, "--poses", capture / "fits", "--preview", "--preview-height", 32]
    common += ["--subdivide", 0, "--batch-size", 4]  # two batches: the second waits for the first
    for name, more in (("serial", []), ("cluster", ["--scheduler", dask_cluster])):
        result = CliRunner().invoke(app, [str(a) for a in [*common, "--out", tmp_path / name, *more]])
        assert result.exit_code == 0, result.output
    serial, cluster = (
        {p.relative_to(tmp_path / n): p for p in (tmp_path / n).rglob("*") if p.is_file()}
        for n in ("serial", "cluster")
    )
    assert sorted(serial) == sorted(cluster)
    assert len([p for p in serial if p.suffix == ".glb"]) == 6
    for name, path in serial.items():
        if path.name == "animate.json":
            ours, theirs = (json.loads(p.read_text()) for p in (path, cluster[name]))
            assert theirs["config"].pop("executor")["scheduler"] == dask_cluster
            ours["config"].pop("executor")
            assert {k: str(v).replace("/serial", "/cluster") for k, v in ours.items() if k != "seconds"} == {
                k: str(v) for k, v in theirs.items() if k != "seconds"
            }
        else:
            assert path.read_bytes() == cluster[name].read_bytes(), name
