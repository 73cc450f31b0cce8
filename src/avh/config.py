"""Presets: named sets of overrides for the stage configs.

Each stage keeps its config dataclass beside its code (fields with docstrings, defaults = the paper's
values); a preset overrides some fields per stage. ``paper`` is the paper's setting (1024² maps,
fc 32, latent 1024, 500 epochs); ``cpu`` trades resolution, network size and epochs so that the whole
pipeline runs in minutes on two CPU cores; its network predicts offsets from the training frames' mean
maps (``base="mean"``), which at this size is worth ~9 dB on held-out frames, and codes the pose locally
(``pose="local"``), which cuts its displacement error on new poses beyond the training poses' reach from
2.70 to 2.48 mm at the same texture PSNR. Its training frames are chosen from a capture of 36 seconds:
poses to learn from are what the network lacks on new poses (a 12-second capture gave it a fifth of the
lead over the mean maps on them). It chooses the paper's 100 of them: a take that opens with a range of
motion (``avh demo``'s) gives two thirds of 60 to the routine's ends, and 100 lift the new poses by
0.3 dB and 0.05 mm (benchmarks/RESULTS.md).
It also trains on every frame mirrored left–right (``mirror=True``, :mod:`avh.model.mirror`): the
capture's actions bend some joints on one side only, and the mirrored frames cut the displacement error
on new poses beyond the training poses' reach from 2.45 to 1.56 mm. Its displacement moves with the bones
(``displacement_frame="skinned"``, :mod:`avh.model.frames`), which cuts the error on real motions' poses
from 6.6 to 2.7 mm. It predicts maps at the bake's 256²: at 128² the clothes' pattern was lost in every
rendered image (the true maps themselves, rendered at 128², scored below the network), and 256² lifts the
rendered avatar on new poses from 18.00 to 18.91 dB PSNR and from 0.715 to 0.788 SSIM, for 2.5× the
training time (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar, cast

from avh.errors import AvhError

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {
        "bake": {"resolution": 1024},
        "model": {"fc": 32, "latent": 1024, "resolution": 1024, "hidden": 256},
        "train": {"epochs": 500, "batch_size": 8, "lr": 0.00131, "gamma": 0.99},
        "select": {"train": 100, "val": 10},
    },
    "cpu": {
        "bake": {"resolution": 256},
        "model": {
            "fc": 16,
            "latent": 128,
            "resolution": 256,
            "hidden": 256,
            "base": "mean",
            "pose": "local",
            "displacement_frame": "skinned",
        },
        "train": {"epochs": 150, "batch_size": 8, "lr": 0.00131, "gamma": 0.99, "mirror": True},
        "select": {"train": 100, "val": 10, "gap": 3},
        "capture": {"frames": 900, "atlas_res": 1024, "triangles": 40_000},
    },
}

C = TypeVar("C")


def stage_config(cls: type[C], stage: str, preset: str | None = None, **overrides: Any) -> C:
    """Build ``cls`` from its defaults, then the preset's values for ``stage``, then ``overrides``
    (``None`` values in ``overrides`` are ignored, so CLI options can pass through unset)."""
    values: dict[str, Any] = {}
    if preset is not None:
        if preset not in PRESETS:
            raise AvhError(f"--preset {preset}: unknown, choose one of {', '.join(PRESETS)}")
        values.update(PRESETS[preset].get(stage, {}))
    values.update({k: v for k, v in overrides.items() if v is not None})
    names = {f.name for f in dataclasses.fields(cast(Any, cls))}
    unknown = set(values) - names
    if unknown:
        raise AvhError(f"{cls.__name__} has no field(s) {', '.join(sorted(unknown))}")
    return cls(**values)
