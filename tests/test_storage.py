import numpy as np
import pytest

from avh.errors import AvhError
from avh.storage import atomic_path, read_exr, read_json, read_png, write_exr, write_json, write_png


def test_exr_round_trip_is_exact(tmp_path):
    rgb = np.random.default_rng(0).normal(size=(16, 8, 3)).astype(np.float32)
    gray = rgb[:, :, 0].copy()
    write_exr(tmp_path / "a.exr", rgb)
    write_exr(tmp_path / "b.exr", gray)
    np.testing.assert_array_equal(read_exr(tmp_path / "a.exr"), rgb)
    np.testing.assert_array_equal(read_exr(tmp_path / "b.exr"), gray)


def test_png_round_trip_keeps_rgb_order(tmp_path):
    image = np.zeros((4, 5, 3), np.uint8)
    image[..., 0] = 200  # red
    write_png(tmp_path / "r.png", image)
    np.testing.assert_array_equal(read_png(tmp_path / "r.png"), image)
    write_png(tmp_path / "g.png", image[..., 0])
    np.testing.assert_array_equal(read_png(tmp_path / "g.png"), image[..., 0])


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "x.json"
    write_json(target, {"a": 1})
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert read_json(target) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_bad_files_name_the_file(tmp_path):
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(AvhError, match="bad.json"):
        read_json(tmp_path / "bad.json")
    with pytest.raises(AvhError, match="nothing.png"):
        read_png(tmp_path / "nothing.png")
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(AvhError, match="bad.exr"):
        read_exr(tmp_path / "bad.exr")


def test_missing_exr_and_wrong_shapes(tmp_path):
    with pytest.raises(AvhError, match="missing.exr"):
        read_exr(tmp_path / "missing.exr")
    with pytest.raises(ValueError):
        write_exr(tmp_path / "x.exr", np.zeros((2, 2, 2), np.float32))
    with pytest.raises(ValueError):
        write_png(tmp_path / "x.png", np.zeros((2, 2), np.float32))


def test_written_files_get_the_usual_permissions(tmp_path):
    import os

    write_json(tmp_path / "p.json", {})
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "p.json").stat().st_mode & 0o777 == 0o666 & ~umask
