"""The size check of a body in metres names the unit its numbers look like."""

import numpy as np
import pytest

from avh.capture.units import check_size, likely_unit
from avh.errors import AvhError

BODY = np.array([[0.0, 0.0, 0.0], [0.4, 0.3, 1.75]])  # a 1.75 m tall person's bounding box


@pytest.mark.parametrize(
    "scale, units, message",
    [
        (1000, "m", "1750 m .*read in metres.*looks like millimetres: --units mm"),
        (100, "m", "175 m .*looks like centimetres: --units cm"),
        (0.1, "mm", "0.175 m .*read in millimetres.*looks like centimetres: --units cm"),
        (0.001, "mm", "0.00175 m .*looks like metres: --units m"),
        (1e6, "m", "1.75e\\+06 m .*not a person's 0.3–3 m in mm, cm or m"),
    ],
)
def test_an_implausible_size_names_the_likely_unit(scale, units, message):
    with pytest.raises(AvhError, match=f"take_1.ply: the body measures {message}"):
        check_size(BODY * scale, "take_1.ply", units)


def test_a_persons_size_passes_in_any_pose():
    assert check_size(BODY, "a") == pytest.approx(1.75)
    assert check_size(BODY[:, [2, 0, 1]], "lying") == pytest.approx(1.75)  # the unit check ignores axes
    assert check_size(BODY * 0.5, "crouching child") == pytest.approx(0.875)
    assert likely_unit(1750.0, "m") == "mm" and likely_unit(1.75, "m") == "m"
