import numpy as np
import pytest

from avh.errors import AvhError
from avh.storage import read_exr, read_png, write_exr, write_png


@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 3)])
def test_exr_round_trip_is_exact(tmp_path, shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    write_exr(tmp_path / "m.exr", array)
    back = read_exr(tmp_path / "m.exr")
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(back, array)
    assert [p.name for p in tmp_path.iterdir()] == ["m.exr"]


def test_png_round_trip_keeps_rgb_order(tmp_path):
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 200  # red
    write_png(tmp_path / "c.png", rgb)
    np.testing.assert_array_equal(read_png(tmp_path / "c.png"), rgb)
    gray = np.arange(24, dtype=np.uint8).reshape(4, 6)
    write_png(tmp_path / "g.png", gray)
    np.testing.assert_array_equal(read_png(tmp_path / "g.png"), gray)


def test_bad_files_raise_avh_error(tmp_path):
    (tmp_path / "bad.exr").write_text("not an exr")
    (tmp_path / "bad.png").write_text("not a png")
    for read, name in ((read_exr, "bad.exr"), (read_png, "bad.png"), (read_exr, "missing.exr")):
        with pytest.raises(AvhError, match=name):
            read(tmp_path / name)


def test_writers_refuse_wrong_shapes(tmp_path):
    with pytest.raises(ValueError):
        write_exr(tmp_path / "x.exr", np.zeros((2, 2, 2), np.float32))
    with pytest.raises(ValueError):
        write_png(tmp_path / "x.png", np.zeros((2, 2), np.float32))
