"""The selection figures: the selected poses rendered (as the paper's figure), and their coverage."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from avh.capture.layout import Capture
from avh.dataset.coverage import plot_coverage
from avh.dataset.select import pose_features
from avh.storage import write_png


def selection_figures(
    capture: Capture, train: list[int], features: str, folder: str | Path
) -> dict[str, float]:
    """Write ``selected_poses.png`` and ``selection_coverage.png`` to ``folder``; returns the coverage
    statistics (:func:`avh.dataset.coverage.coverage_stats`)."""
    from avh.body import load_body
    from avh.render.bodies import pose_grid

    folder = Path(folder)
    poses = np.stack([capture.fits[f].pose for f in capture.frames])
    rows = np.searchsorted(np.asarray(capture.frames), train)
    body = load_body(capture.body_model)
    write_png(folder / "selected_poses.png", pose_grid(body, poses[rows], capture.shape))
    return plot_coverage(pose_features(poses, features), rows, folder / "selection_coverage.png")
