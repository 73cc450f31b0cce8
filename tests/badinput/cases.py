"""The bad-input table: per stage, command lines that must fail with one line naming what is wrong.

Each case is ``(id, command line, names, setup)``. The command line and the names are formatted with the
world's folders (``{capture}``, ``{fits}``, ``{bake}``, ``{dataset}``, ``{run}``, ``{package}``,
``{animation}``, ``{file}``: a plain file), ``{out}`` (a new folder of the case's own), ``{ro}`` (a
read-only folder) and ``{v}`` (the damaged input ``setup`` made). ``names`` must all be in the error
line: the option, file or folder at fault, and what is wrong.
"""

import io
import json
import os
import pickle

import cv2
import numpy as np
import torch

from badinput.variants import FOLDER, cut, drop, folder_of, json_edit, put, run_on, variant


class _Evil:
    def __reduce__(self):
        return (os.system, ("false",))


EVIL_PICKLE = pickle.dumps(_Evil())
"""A pickle that runs a program when loaded without restriction."""

TINY = "--fc 4 --latent 16 --resolution 16 --hidden 16 --epochs 1 --no-progress --no-tensorboard --device cpu"
"""The world's run's settings (the tiny model)."""
BAKE = "--res 16 --visibility-rays 4 --registration-iterations 2"
"""The world's bake's settings."""


def _options(command: str, rows: list[tuple[str, str]]) -> list[tuple]:
    """Option cases: ``command`` with each ``(option, value)``; the error names the option."""
    return [
        (f"{command.split()[0]}{option}={value}", f"{command} {option} {value}", (option,), None)
        for option, value in rows
    ]


SYNTH = _options(
    "capture synth --out {out}/cap --frames 2",
    [
        ("--frames", "0"),
        ("--frames", "-5"),
        ("--frames", "many"),
        ("--seed", "-1"),
        ("--gt-res", "4"),
        ("--atlas-res", "16"),
        ("--atlas-res", "100000"),
        ("--triangles", "0"),
        ("--triangles", "-20000"),
        ("--segment-length", "0"),
        ("--subdivision", "3"),
        ("--subdivision", "-1"),
        ("--broken-every", "0"),
    ],
) + [
    (
        "synth-motion-missing",
        "capture synth --out {out}/c --motion {out}/none.npz",
        ("none.npz", "not found"),
        None,
    ),
    (
        "synth-motion-garbage",
        "capture synth --out {out}/c --motion {v}/m.npz",
        ("m.npz",),
        folder_of({"m.npz": "junk"}),
    ),
    ("synth-fit-noise-negative", "capture synth --out {out}/c --fit-noise -1", ("--fit-noise",), None),
    ("synth-out-file", "capture synth --out {file} --frames 2", ("{file}", "is a file"), None),
    ("synth-out-empty", "capture synth --out '' --frames 2", ("--out", "an empty path"), None),
    ("synth-out-under-file", "capture synth --out {file}/cap --frames 2", ("{file}", "is a file"), None),
    ("synth-out-readonly", "capture synth --out {ro}/cap --frames 2", ("{ro}", "read-only"), None),
    (
        "synth-other-settings",
        "capture synth --out {capture} --frames 3",
        ("{capture}", "other settings", "frames"),
        None,
    ),
    ("synth-into-a-bake", "capture synth --out {bake} --frames 2", ("{bake}", "avh bake"), None),
]

IMPORT_SOURCES = "{capture}/scans --fits {capture}/fits/easymocap"
IMPORT = _options(
    f"capture import {IMPORT_SOURCES} --out {{out}}/imp",
    [
        ("--fps", "0"),
        ("--fps", "-25"),
        ("--fps", "nan"),
        ("--world-up", "up"),
        ("--units", "inch"),
        ("--body-model", "mano"),
        ("--person-id", "-1"),
        ("--workers", "0"),
    ],
) + [
    (
        "import-no-scans",
        "capture import {out}/none --fits {capture}/fits/easymocap --out {out}/i",
        ("none", "not found"),
        None,
    ),
    (
        "import-no-fits",
        "capture import {capture}/scans --fits {out}/none --out {out}/i",
        ("none", "not found"),
        None,
    ),
    (
        "import-empty-scans",
        "capture import {v} --fits {capture}/fits/easymocap --out {out}/i",
        ("{v}", "no scans"),
        folder_of({"notes.txt": ""}),
    ),
    (
        "import-garbage-fit",
        "capture import {capture}/scans --fits {v}/000000.json --out {out}/i",
        ("000000.json",),
        folder_of({"000000.json": "{"}),
    ),
    (
        "import-garbage-npz",
        "capture import {capture}/scans --fits {v}/m.npz --out {out}/i",
        ("m.npz",),
        folder_of({"m.npz": b"PK\x03\x04junk"}),
    ),
    *[
        (
            f"import-scan-{name}",
            "capture import {v} --fits {capture}/fits/easymocap --world-up y --out {out}/i",
            ("{v}/000000.obj", *expected),
            folder_of({"000000.obj": obj} | extra),
        )
        for name, obj, extra, expected in [
            ("no-faces", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", {}, ("no faces",)),
            ("nan", "v nan 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n", {}, ("NaN",)),
            ("no-colour", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", {}, ("no colour",)),
            (
                "in-mm",
                "v 0 0 0 1 0 0\nv 400 0 0 1 0 0\nv 0 1750 0 1 0 0\nf 1 2 3\n",
                {},
                ("1750 m", "looks like millimetres: --units mm"),
            ),
        ]
    ],
    (
        "import-scan-texture-missing",
        "capture import {v} --fits {capture}/fits/easymocap --world-up y --out {out}/i",
        ("{v}/gone.png", "not found"),
        folder_of(
            {
                "000000.obj": "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
                "m.mtl": "newmtl a\nmap_Kd gone.png\n",
            }
        ),
    ),
    ("import-out-file", f"capture import {IMPORT_SOURCES} --out {{file}}", ("{file}", "is a file"), None),
    ("import-out-readonly", f"capture import {IMPORT_SOURCES} --out {{ro}}/i", ("{ro}", "read-only"), None),
    (
        "import-into-synth",
        f"capture import {IMPORT_SOURCES} --out {{capture}}",
        ("{capture}", "avh capture synth"),
        None,
    ),
]

CAPTURE_DAMAGE = [
    ("missing-capture.json", {"capture.json": None}, ("{v}/capture.json", "not found")),
    ("capture.json-not-json", {"capture.json": "{"}, ("{v}/capture.json", "not valid JSON")),
    ("capture.json-a-list", {"capture.json": "[1, 2]"}, ("{v}/capture.json", "JSON object")),
    ("capture.json-no-fps", {"capture.json": drop("fps")}, ("{v}/capture.json", "'fps'")),
    ("capture.json-fps-0", {"capture.json": put("fps", 0)}, ("{v}/capture.json", "'fps'")),
    ("capture.json-fps-text", {"capture.json": put("fps", "fast")}, ("{v}/capture.json", "'fps'")),
    (
        "capture.json-body-model",
        {"capture.json": put("body_model", "mano")},
        ("{v}/capture.json", "body_model", "mano"),
    ),
    ("capture.json-frames-text", {"capture.json": put("frames", "all")}, ("{v}/capture.json", "'frames'")),
    ("capture.json-frames-empty", {"capture.json": put("frames", [])}, ("{v}/capture.json", "'frames'")),
    ("capture.json-frame-twice", {"capture.json": put("frames", [0, 1, 1])}, ("{v}/capture.json", "twice")),
    ("capture.json-frame-missing", {"capture.json": put("frames", [0, 7])}, ("000007",)),
    (
        "shape.json-short",
        {"fits/shape.json": json_edit(lambda d: d.update(shape=d["shape"][:4]))},
        ("{v}/fits/shape.json", "4 values"),
    ),
    ("shape.json-not-json", {"fits/shape.json": "shape"}, ("{v}/fits/shape.json", "not valid JSON")),
    ("shape.json-text", {"fits/shape.json": put("shape", ["tall"])}, ("{v}/fits/shape.json", "not numeric")),
    ("shape.json-nan", {"fits/shape.json": put("shape", [float("nan")] * 6)}, ("{v}/fits/shape.json", "NaN")),
    (
        "fit-22-joints",
        {"fits/000002.json": json_edit(lambda d: d.update(pose=d["pose"][:22]))},
        ("{v}/fits/000002.json", "22 joints"),
    ),
    (
        "fit-nan-pose",
        {"fits/000001.json": json_edit(lambda d: d["pose"][0].__setitem__(0, float("nan")))},
        ("{v}/fits/000001.json", "NaN"),
    ),
    ("fit-no-pose", {"fits/000001.json": drop("pose")}, ("{v}/fits/000001.json", "'pose'")),
    (
        "fit-short-translation",
        {"fits/000001.json": put("translation", [0, 0])},
        ("{v}/fits/000001.json", "'translation'"),
    ),
    ("fit-scale-0", {"fits/000001.json": put("scale", 0)}, ("{v}/fits/000001.json", "'scale'")),
    ("fit-missing", {"fits/000003.json": None}, ("{v}/fits/000003.json", "not found")),
    ("scan-folder-missing", {"scans/000004": None}, ("{v}/scans/000004", "not found")),
    (
        "scan-two-meshes",
        {"scans/000001/scan.obj": None, "scans/000001/a.ply": "", "scans/000001/b.ply": ""},
        ("{v}/scans/000001", "2 mesh files"),
    ),
    ("capture.json-a-folder", {"capture.json": FOLDER}, ("{v}/capture.json", "is a folder")),
    (
        "truth-broken-frames",
        {"ground_truth/ground_truth.json": put("broken_frames", "some")},
        ("{v}/ground_truth/ground_truth.json", "broken_frames"),
    ),
]
"""Damage to a capture folder that every stage reading it must name."""


def _capture_cases(stage: str, command: str, which: tuple[str, ...] = ()) -> list[tuple]:
    """``command`` on each damaged capture of ``CAPTURE_DAMAGE`` named in ``which`` (default: all)."""
    return [
        (f"{stage}-{name}", command, names, variant("capture", edits))
        for name, edits, names in CAPTURE_DAMAGE
        if not which or name in which
    ]


FIT = (
    _options(
        "fit {capture} --out {out}/f",
        [
            ("--frames", ","),
            ("--frames", "x,y"),
            ("--frames", "selected"),
            ("--workers", "0"),
            ("--workers", "-3"),
            ("--cluster", "local:0"),
            ("--scheduler", "nowhere"),
            ("--retries", "-1"),
            ("--rounds", "-1"),
            ("--iterations", "0"),
            ("--pose-sigma-deg", "0"),
            ("--pose-weight", "nan"),
            ("--kernel-scale", "-0.01"),
            ("--scan-weight", "2"),
            ("--scan-samples", "0"),
            ("--max-distance", "0"),
            ("--min-normal-dot", "1.5"),
            ("--shape-frames", "-1"),
            ("--shape-sigma", "inf"),
            ("--min-matched", "1.5"),
            ("--step", "0"),
        ],
    )
    + _capture_cases("fit", "fit {v} --out {out}/f --frames 0")
    + [
        ("fit-no-capture", "fit {out}/none --out {out}/f", ("none", "not found"), None),
        (
            "fit-capture-lying-down",  # every fit turned −90° about X: the body along +Y, not anny's +Z
            "fit {v} --out {out}/f --frames 0",
            ("{v}/fits", "looks y-up", "--world-up y"),
            variant(
                "capture", {f"fits/{f:06d}.json": put("global_rotation", [-1.5708, 0, 0]) for f in range(6)}
            ),
        ),
        ("fit-unknown-frame", "fit {capture} --out {out}/f --frames 99", ("99",), None),
        (
            "fit-into-its-fits",
            "fit {capture} --out {capture}/fits --frames 0",
            ("{capture}/fits", "own fits folder"),
            None,
        ),
        ("fit-out-file", "fit {capture} --out {file}", ("{file}", "is a file"), None),
        ("fit-out-under-file", "fit {capture} --out {file}/f", ("{file}", "is a file"), None),
        ("fit-out-readonly", "fit {capture} --out {ro}/f --frames 0", ("{ro}", "read-only"), None),
        ("fit-into-a-bake", "fit {capture} --out {bake} --frames 0", ("{bake}", "avh bake"), None),
        (
            "fit-other-settings",
            "fit {capture} --out {fits} --frames 0 --shape-frames 0 --rounds 2 --iterations 3",
            ("{fits}", "other settings", "rounds"),
            None,
        ),
    ]
)

BAKE_CASES = (
    _options(
        "bake {capture} --out {out}/b --frames 0",
        [
            ("--res", "0"),
            ("--res", "-128"),
            ("--res", "4"),
            ("--res", "100000"),
            ("--res", "big"),
            ("--workers", "0"),
            ("--cluster", "local:0"),
            ("--cluster", "slurm"),
            ("--scheduler", "tcp://host:99999"),
            ("--frames", ","),
            ("--frames", "first"),
            ("--visibility-rays", "0"),
            ("--inpaint-radius", "0"),
            ("--inpaint-band", "-1"),
            ("--distance-clip", "0"),
            ("--max-median-distance", "-1"),
            ("--max-degenerate-fraction", "2"),
            ("--ray-offset", "-1"),
            ("--weld-tolerance", "nan"),
            ("--registration-iterations", "0"),
            ("--registration-max-distance", "0"),
            ("--registration-min-normal-dot", "2"),
            ("--registration-cg-iterations", "0"),
            ("--registration-laplacian-weight", "-1"),
            ("--preset", "fast"),
        ],
    )
    + _options(
        "bake {capture} --out {out}/b --frames selected",
        [
            ("--train", "0"),
            ("--train", "99"),
            ("--val", "0"),
            ("--gap", "-1"),
            ("--min-confidence", "2"),
            ("--features", "quaternions"),
            ("--seed", "-1"),
        ],
    )
    + _capture_cases(
        "bake",
        "bake {v} --out {out}/b --frames 0",
        (
            "capture.json-body-model",
            "shape.json-short",
            "fit-22-joints",
            "fit-nan-pose",
            "capture.json-frame-twice",
        ),
    )
    + [
        ("bake-no-capture", "bake {out}/none --out {out}/b", ("none", "capture folder not found"), None),
        ("bake-unknown-frame", "bake {capture} --out {out}/b --frames 99", ("99",), None),
        ("bake-negative-frame", "bake {capture} --out {out}/b --frames -1", ("-1",), None),
        (
            "bake-fits-missing",
            "bake {capture} --out {out}/b --fits {out}/none",
            ("none", "not a fits folder"),
            None,
        ),
        (
            "bake-fits-not-fits",
            "bake {capture} --out {out}/b --fits {run}",
            ("{run}", "not a fits folder"),
            None,
        ),
        (
            "bake-fits-short-shape",
            "bake {capture} --out {out}/b --frames 0 --fits {v}",
            ("{v}/shape.json", "4 values"),
            variant("fits", {"shape.json": json_edit(lambda d: d.update(shape=d["shape"][:4]))}),
        ),
        (
            "bake-true-fits-not-synthetic",
            "bake {v} --out {out}/b --fits true",
            ("{v}", "ground truth"),
            variant("capture", {"ground_truth": None}),
        ),
        (
            "bake-refine-provided",
            "bake {capture} --out {out}/b --refine",
            ("--refine", "--fits FOLDER"),
            None,
        ),
        ("bake-align-unknown", "bake {capture} --out {out}/b --align flow", ("--align", "flow"), None),
        (
            "bake-align-texels-zero",
            "bake {capture} --out {out}/b --align-texels 0",
            ("--align-texels",),
            None,
        ),
        ("bake-out-file", "bake {capture} --out {file}", ("{file}", "is a file"), None),
        ("bake-out-under-file", "bake {capture} --out {file}/b", ("{file}", "is a file"), None),
        ("bake-out-readonly", "bake {capture} --out {ro}/b --frames 0", ("{ro}", "read-only"), None),
        (
            "bake-into-the-capture",
            "bake {capture} --out {capture} --frames 0",
            ("{capture}", "avh capture synth"),
            None,
        ),
        ("bake-into-fits", "bake {capture} --out {fits} --frames 0", ("{fits}", "avh fit"), None),
        (
            "bake-other-resolution",
            "bake {capture} --out {bake} --frames 0 --res 32 --visibility-rays 4 --registration-iterations 2",
            ("{bake}", "other settings", "resolution: 16 → 32"),
            None,
        ),
        (
            "bake-other-fits",
            f"bake {{capture}} --out {{bake}} --frames 0 {BAKE} --fits true",
            ("{bake}", "other settings", "fits: provided → true"),
            None,
        ),
        (
            "bake-refine-other-fit-settings",
            "bake {capture} --out {out}/b --frames 0 --fits {fits} --refine",
            ("{fits}", "other settings", "shape_frames"),
            None,
        ),
    ]
)

SELECT = (
    _options(
        "select {capture} --out {out}/s.json",
        [
            ("--train", "0"),
            ("--train", "7"),
            ("--val", "-1"),
            ("--gap", "-2"),
            ("--min-confidence", "-0.5"),
            ("--features", "euler"),
            ("--seed", "-1"),
        ],
    )
    + _capture_cases(
        "select",
        "select {v} --out {out}/s.json --train 2 --val 1 --gap 0",
        ("fit-22-joints", "capture.json-not-json", "fit-nan-pose"),
    )
    + [
        (
            "select-out-folder",
            "select {capture} --out {fits} --train 2 --val 1 --gap 0",
            ("{fits}", "is a folder"),
            None,
        ),
        (
            "select-out-under-file",
            "select {capture} --out {file}/s.json --train 2 --val 1 --gap 0",
            ("{file}", "is a file"),
            None,
        ),
        (
            "select-out-readonly",
            "select {capture} --out {ro}/s.json --train 2 --val 1 --gap 0",
            ("{ro}",),
            None,
        ),
        (
            "select-figures-file",
            "select {capture} --out {out}/s.json --train 2 --val 1 --gap 0 --figures {file}",
            ("{file}", "is a file"),
            None,
        ),
    ]
)

TRAIN_ON = "train {dataset} --out {out}/run " + TINY
PNG_1X1 = cv2.imencode(".png", np.zeros((1, 1), np.uint8))[1].tobytes()
"""A valid 1 × 1 gray PNG."""

DATASET_DAMAGE = [
    ("dataset.json-missing", {"dataset.json": None}, ("{v}/dataset.json", "not found")),
    ("dataset.json-not-json", {"dataset.json": "[{"}, ("{v}/dataset.json", "not valid JSON")),
    ("dataset.json-format", {"dataset.json": put("format", "maps")}, ("{v}/dataset.json", "format")),
    (
        "dataset.json-nan-pose",
        {"dataset.json": json_edit(lambda d: d["train"][0]["pose"][0].__setitem__(0, float("nan")))},
        ("{v}/dataset.json", "NaN"),
    ),
    (
        "dataset.json-pose-text",
        {"dataset.json": json_edit(lambda d: d["train"][0].__setitem__("pose", "A"))},
        ("{v}/dataset.json",),
    ),
    ("dataset.json-no-val", {"dataset.json": put("val", [])}, ("{v}/dataset.json", "no val frames")),
    (
        "dataset.json-resolution-0",
        {"dataset.json": put("resolution", 0)},
        ("{v}/dataset.json", "'resolution'"),
    ),
    ("dataset.json-no-train", {"dataset.json": drop("train")}, ("{v}/dataset.json", "malformed")),
    (
        "exr-cut",
        {"frames/000000/displacement.exr": cut(0.5)},
        ("{v}/frames/000000/displacement.exr", "not a readable EXR"),
    ),
    (
        "exr-empty",
        {"frames/000001/confidence.exr": b""},
        ("{v}/frames/000001/confidence.exr", "not a readable EXR"),
    ),
    (
        "exr-missing",
        {"frames/000002/visibility_w.exr": None},
        ("{v}/frames/000002/visibility_w.exr", "not found"),
    ),
    (
        "png-cut",
        {"frames/000003/texture.png": cut(0.4)},
        ("{v}/frames/000003/texture.png", "not a readable PNG"),
    ),
    ("png-wrong-size", {"frames/000000/valid.png": PNG_1X1}, ("{v}/frames/000000/valid.png", "shape (1, 1)")),
    ("frame-missing", {"frames/000004": None}, ("{v}/frames/000004",)),
]
"""Damage to a dataset folder (the world's: frames 0–3 train, 4–5 validate) that training must name."""


def _train_cases() -> list[tuple]:
    damaged = [
        (f"train-{name}", f"train {{v}} --out {{out}}/run {TINY}", names, variant("dataset", edits))
        for name, edits, names in DATASET_DAMAGE
    ]
    cut_on_disk = variant("dataset", {"frames/000005/displacement.exr": cut(0.3)})
    names = ("{v}/frames/000005/displacement.exr", "not a readable EXR")
    return [
        *damaged,
        (
            "train-from-disk-exr-cut",
            f"train {{v}} --out {{out}}/run {TINY} --no-in-memory",
            names,
            cut_on_disk,
        ),
    ]


TRAIN = (
    _options(
        TRAIN_ON,
        [
            ("--epochs", "0"),
            ("--epochs", "-1"),
            ("--batch-size", "0"),
            ("--lr", "0"),
            ("--lr", "-0.1"),
            ("--lr", "nan"),
            ("--lr", "inf"),
            ("--gamma", "0"),
            ("--gamma", "1.5"),
            ("--beta1", "1"),
            ("--beta2", "-0.1"),
            ("--seed", "-1"),
            ("--device", "tpu"),
            ("--device", "cuda:x"),
            ("--device", "cuda:7"),
            ("--checkpoint-every", "0"),
            ("--num-workers", "-1"),
            ("--fc", "0"),
            ("--fc", "3"),
            ("--latent", "3"),
            ("--resolution", "64"),
            ("--hidden", "0"),
            ("--upsample", "nearest"),
            ("--base", "median"),
            ("--preset", "laptop"),
        ],
    )
    + _train_cases()
    + [
        (
            "train-no-dataset",
            f"train {{out}}/none --out {{out}}/run {TINY}",
            ("none", "dataset.json", "not found"),
            None,
        ),
        ("train-resume-nothing", f"{TRAIN_ON} --resume", ("--resume", "no checkpoint"), None),
        ("train-resume-and-force", f"{TRAIN_ON} --resume --force", ("--resume", "--force"), None),
        ("train-out-file", f"train {{dataset}} --out {{file}} {TINY}", ("{file}", "is a file"), None),
        (
            "train-into-its-dataset",
            f"train {{dataset}} --out {{dataset}} {TINY}",
            ("{dataset}", "dataset folder"),
            None,
        ),
        ("train-out-readonly", f"train {{dataset}} --out {{ro}}/run {TINY}", ("{ro}", "read-only"), None),
        (
            "train-other-settings",
            f"train {{dataset}} --out {{run}} {TINY} --latent 32",
            ("{run}", "other settings", "latent: 16 → 32"),
            None,
        ),
        (
            "train-again-without-resume",
            f"train {{dataset}} --out {{run}} {TINY} --batch-size 4",
            ("{run}", "--resume continues it"),
            None,
        ),
        (
            "train-resume-other-lr",
            "train {dataset} --out {run} --resume --lr 0.1",
            ("{run}", "other settings", "lr"),
            None,
        ),
    ]
)

RUN_DAMAGE = {
    "best-missing": ({"best.pt": None}, ("{v}/best.pt", "not found")),
    "best-garbage": ({"best.pt": "weights"}, ("{v}/best.pt", "not a readable checkpoint")),
    "best-cut": ({"best.pt": cut(0.5)}, ("{v}/best.pt", "not a readable checkpoint")),
    "best-malicious": ({"best.pt": EVIL_PICKLE}, ("{v}/best.pt", "not a readable checkpoint")),
    "config-list": ({"config.json": "[]"}, ("{v}/config.json", "names no dataset")),
    "config-no-dataset": ({"config.json": drop("dataset")}, ("{v}/config.json", "names no dataset")),
    "best-a-folder": ({"best.pt": FOLDER}, ("{v}/best.pt", "is a folder")),
    "best-fc-0": ({"best.pt": lambda old: _checkpoint_with(old, fc=0)}, ("{v}/best.pt", "not an avh model")),
}
"""Damage to a run folder that every stage loading the run must name."""


def _checkpoint_with(old: bytes, **model_config) -> bytes:
    """A model checkpoint whose model config has ``model_config`` changed."""
    checkpoint = torch.load(io.BytesIO(old), weights_only=True)
    checkpoint["model_config"].update(model_config)
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    return buffer.getvalue()


def _run_cases(stage: str, command: str, which: tuple[str, ...]) -> list[tuple]:
    return [
        (f"{stage}-{name}", command, RUN_DAMAGE[name][1], variant("run", RUN_DAMAGE[name][0]))
        for name in which
    ]


EVALUATE = (
    _options(
        "evaluate {run}",
        [
            ("--device", "tpu"),
            ("--truth-frames", "-1"),
            ("--novel-poses", "-1"),
            ("--image-poses", "-1"),
            ("--image-cameras", "-2"),
            ("--image-size", "8"),
        ],
    )
    + _run_cases(
        "evaluate",
        "evaluate {v}",
        ("best-missing", "best-garbage", "best-malicious", "best-a-folder", "best-fc-0", "config-list"),
    )
    + [
        ("evaluate-no-run", "evaluate {out}/none", ("none",), None),
        ("evaluate-no-dataset", "evaluate {run} --dataset {out}/none", ("none", "dataset.json"), None),
        (
            "evaluate-other-resolution",
            "evaluate {run} --dataset {v}",
            ("{v}/dataset.json", "8² maps"),
            variant("dataset", {"dataset.json": put("resolution", 8)}),
        ),
        (
            "evaluate-config-no-dataset",
            "evaluate {v}",
            RUN_DAMAGE["config-no-dataset"][1],
            variant("run", RUN_DAMAGE["config-no-dataset"][0]),
        ),
    ]
)

EXPORT = (
    _options("export-onnx {run} --out {out}/m.onnx", [("--opset", "3"), ("--opset", "21"), ("--opset", "x")])
    + _run_cases(
        "export", "export-onnx {v} --out {out}/m.onnx", ("best-missing", "best-cut", "best-malicious")
    )
    + [
        ("export-out-folder", "export-onnx {run} --out {run}", ("{run}", "is a folder"), None),
        ("export-out-under-file", "export-onnx {run} --out {file}/m.onnx", ("{file}", "is a file"), None),
        ("export-out-readonly", "export-onnx {run} --out {ro}/m.onnx", ("{ro}",), None),
    ]
)

POSES = "--poses {capture}/fits"
ANIMATE = _options(
    f"animate {{run}} {POSES} --out {{out}}/a",
    [
        ("--every", "0"),
        ("--max-frames", "0"),
        ("--device", "tpu"),
        ("--subdivide", "-1"),
        ("--subdivide", "9"),
        ("--format", "fbx"),
        ("--video", "avi"),
        ("--fps", "0"),
        ("--fps", "nan"),
        ("--preview-height", "0"),
        ("--batch-size", "0"),
        ("--world-up", "up"),
        ("--world-front", "forward"),
        ("--person-id", "-1"),
    ],
) + [
    ("animate-nothing", "animate {run} --out {out}/a", ("--poses", "--motion"), None),
    (
        "animate-both",
        f"animate {{run}} {POSES} --motion {{capture}}/fits/easymocap --out {{out}}/a",
        ("--poses", "--motion"),
        None,
    ),
    (
        "animate-poses-missing",
        "animate {run} --poses {out}/none.json --out {out}/a",
        ("none.json", "not found"),
        None,
    ),
    (
        "animate-poses-empty",
        "animate {run} --poses {v} --out {out}/a",
        ("{v}", "no fit files"),
        folder_of({"notes.txt": ""}),
    ),
    (
        "animate-22-joints",
        "animate {run} --poses {v}/fits/000002.json --out {out}/a",
        ("000002.json", "22 joints"),
        variant("capture", {"fits/000002.json": json_edit(lambda d: d.update(pose=d["pose"][:22]))}),
    ),
    (
        "animate-nan-pose",
        "animate {run} --poses {v}/fits --out {out}/a",
        ("{v}/fits/000001.json", "NaN"),
        variant(
            "capture", {"fits/000001.json": json_edit(lambda d: d["pose"][0].__setitem__(0, float("inf")))}
        ),
    ),
    (
        "animate-pose-not-json",
        "animate {run} --poses {v}/000000.json --out {out}/a",
        ("000000.json", "not valid JSON"),
        folder_of({"000000.json": "pose"}),
    ),
    (
        "animate-motion-missing",
        "animate {run} --motion {out}/none.npz --out {out}/a",
        ("none.npz", "not found"),
        None,
    ),
    (
        "animate-motion-garbage",
        "animate {run} --motion {v}/m.npz --out {out}/a",
        ("m.npz",),
        folder_of({"m.npz": "PK"}),
    ),
    (
        "animate-motion-bvh-garbage",
        "animate {run} --motion {v}/walk.bvh --out {out}/a",
        ("walk.bvh", "not a BVH file"),
        folder_of({"walk.bvh": "HIERARCHY\nROOT"}),
    ),
    (
        "animate-motion-bvh-no-names",
        "animate {run} --motion {v}/walk.bvh --out {out}/a",
        ("walk.bvh", "--joint-map"),
        folder_of(
            {
                "walk.bvh": "HIERARCHY\nROOT a\n{ OFFSET 0 0 0 CHANNELS 3 Xposition Yposition Zposition }\n"
                "MOTION\nFrames: 1\nFrame Time: 0.04\n0 0 0\n"
            }
        ),
    ),
    (
        "animate-motion-keypoints",
        "animate {run} --motion {v} --out {out}/a",
        ("000000.json", "keypoints3d"),
        folder_of({"000000.json": '[{"id": 0, "keypoints3d": [[0, 0, 0, 1]]}]'}),
    ),
    (
        "animate-motion-wrong-up",  # an SMPL body standing along Y, read in EasyMocap's Z-up world
        "animate {run} --motion {v} --out {out}/a",
        ("{v}", "looks y-up", "--world-up y"),
        folder_of(
            {
                "000000.json": json.dumps(
                    [{"id": 0, "Rh": [[0, 0, 0]], "Th": [[0, 0.9, 0]], "poses": [[0] * 72]}]
                )
            }
        ),
    ),
    ("animate-out-file", f"animate {{run}} {POSES} --out {{file}}", ("{file}", "is a file"), None),
    ("animate-out-readonly", f"animate {{run}} {POSES} --out {{ro}}/a", ("{ro}", "read-only"), None),
    (
        "animate-no-run",
        f"animate {{out}}/none {POSES} --out {{out}}/a",
        ("none", "run folder not found"),
        None,
    ),
    (
        "animate-dataset-body-model",
        f"animate {{v}}/run {POSES} --out {{out}}/a",
        ("{v}/dataset/dataset.json", "body_model", "mano"),
        run_on({"dataset.json": put("body_model", "mano")}),
    ),
    (
        "animate-dataset-short-shape",
        f"animate {{v}}/run {POSES} --out {{out}}/a",
        ("{v}/dataset/dataset.json", "'shape'"),
        run_on({"dataset.json": put("shape", [0.5])}),
    ),
    (
        "animate-dataset-no-shape",
        f"animate {{v}}/run {POSES} --out {{out}}/a",
        ("{v}/dataset/dataset.json", "'shape'"),
        run_on({"dataset.json": drop("shape")}),
    ),
    (
        "animate-best-malicious",
        f"animate {{v}} {POSES} --out {{out}}/a",
        ("best.pt",),
        variant("run", {"best.pt": EVIL_PICKLE}),
    ),
]

EXPORT_AVATAR = _options(
    "export-avatar {run} --out {out}/p",
    [("--influences", "5"), ("--influences", "0"), ("--fps", "0"), ("--fps", "-30")],
) + [
    ("avatar-motion-missing", "export-avatar {run} --out {out}/p --motion {out}/none", ("none",), None),
    (
        "avatar-motion-garbage",
        "export-avatar {run} --out {out}/p --motion {v}/m.npz",
        ("m.npz",),
        folder_of({"m.npz": "junk"}),
    ),
    ("avatar-out-file", "export-avatar {run} --out {file}", ("{file}", "is a file"), None),
    ("avatar-out-readonly", "export-avatar {run} --out {ro}/p", ("{ro}", "read-only"), None),
    ("avatar-no-run", "export-avatar {out}/none --out {out}/p", ("none", "run folder not found"), None),
]

REPORT = _options("report {run} --out {out}/r.html", [("--compared", "-1")]) + [
    ("report-no-run", "report {out}/none", ("none", "not a run folder"), None),
    (
        "report-log-garbage",
        "report {v} --out {out}/r.html",
        ("{v}/log.csv", "not a training log"),
        variant("run", {"log.csv": "epoch,loss\nfirst,low\n"}),
    ),
    (
        "report-log-empty",
        "report {v} --out {out}/r.html",
        ("{v}/log.csv", "no epoch"),
        variant("run", {"log.csv": ""}),
    ),
    (
        "report-log-cut",
        "report {v} --out {out}/r.html",
        ("{v}/log.csv",),
        variant("run", {"log.csv": lambda old: old[: old.index(b"\n") + 8]}),
    ),
    (
        "report-config-list",
        "report {v} --out {out}/r.html",
        ("{v}/config.json",),
        variant("run", {"config.json": "[]"}),
    ),
    (
        "report-config-no-model",
        "report {v} --out {out}/r.html",
        ("{v}/config.json",),
        variant("run", {"config.json": drop("model")}),
    ),
    (
        "report-metrics-garbage",
        "report {v} --out {out}/r.html",
        ("{v}/metrics.json",),
        variant("run", {"metrics.json": '{"frames": 1}'}),
    ),
    (
        "report-animation-missing",
        "report {run} --out {out}/r.html --animation {out}/none",
        ("--animation", "none"),
        None,
    ),
    (
        "report-animation-garbage",
        "report {run} --out {out}/r.html --animation {animation}",
        ("{animation}/animate.json",),
        None,
    ),
    (
        "report-avatar-missing",
        "report {run} --out {out}/r.html --avatar {out}/none",
        ("--avatar", "none"),
        None,
    ),
    (
        "report-avatar-garbage",
        "report {run} --out {out}/r.html --avatar {package}",
        ("{package}/avatar.json",),
        None,
    ),
    (
        "report-figures-missing",
        "report {run} --out {out}/r.html --figures {out}/none",
        ("--figures", "none"),
        None,
    ),
    ("report-out-folder", "report {run} --out {run}", ("{run}", "is a folder"), None),
    ("report-out-under-file", "report {run} --out {file}/r.html", ("{file}", "is a file"), None),
    ("report-out-readonly", "report {run} --out {ro}/r.html", ("{ro}",), None),
]

VIEW = [
    ("view-port-high", "view {package} --no-browser --port 70000", ("--port",), None),
    ("view-port-negative", "view {package} --no-browser --port -1", ("--port",), None),
    ("view-port-text", "view {package} --no-browser --port http", ("--port",), None),
    ("view-no-package", "view {out}/none --no-browser", ("none", "no avatar.json"), None),
    ("view-not-a-package", "view {run} --no-browser", ("no avatar.json",), None),
]

SWEEP = [
    ("sweep-configs-text", "sweep {dataset} --out {out}/s --configs big", ("--configs",), None),
    ("sweep-configs-zero", "sweep {dataset} --out {out}/s --configs 0:16", ("--configs",), None),
    (
        "sweep-configs-not-power",
        "sweep {dataset} --out {out}/s --configs 3:16 --resolution 16",
        ("--configs 3:16", "power of two"),
        None,
    ),
    (
        "sweep-configs-latent",
        "sweep {dataset} --out {out}/s --configs 4:6 --resolution 16",
        ("--configs 4:6", "divisible"),
        None,
    ),
    ("sweep-epochs", "sweep {dataset} --out {out}/s --configs 4:16 --epochs 0", ("--epochs",), None),
]

DEMO = _options(
    "demo --out {out}/demo", [("--preset", "fast"), ("--frames", "0"), ("--workers", "0"), ("--seed", "-1")]
) + [
    ("demo-out-file", "demo --out {file} --frames 200", ("{file}", "is a file"), None),
    ("demo-too-few-frames", "demo --out {out}/demo --frames 5", ("--frames 5", "at least 110"), None),
]

BODY = [
    ("body-unknown-model", "body info --model mano", ("mano",), None),
    (
        "body-smpl-missing",
        "body info --model smpl --model-path {out}/SMPL.pkl --uv-path {out}/uv.obj",
        ("SMPL.pkl",),
        None,
    ),
    (
        "body-smpl-malicious",
        "body info --model smpl --model-path {v}/SMPL.pkl --uv-path {v}/uv.obj",
        ("SMPL.pkl",),
        folder_of({"SMPL.pkl": EVIL_PICKLE, "uv.obj": "vt 0 0\n"}),
    ),
]

COMMAND_LINE = [
    ("unknown-command", "paint {capture}", ("paint",), None),
    ("unknown-option", "bake {capture} --out {out}/b --colour red", ("--colour",), None),
    ("missing-argument", "bake --out {out}/b", ("Missing argument",), None),
    ("missing-option", "bake {capture}", ("--out",), None),
    ("option-without-value", "bake {capture} --out", ("--out",), None),
    ("bool-with-value", "train {dataset} --out {out}/r --resume=maybe", ("--resume",), None),
]

CASES = (
    SYNTH
    + IMPORT
    + FIT
    + BAKE_CASES
    + SELECT
    + TRAIN
    + EVALUATE
    + EXPORT
    + ANIMATE
    + EXPORT_AVATAR
    + REPORT
    + VIEW
    + SWEEP
    + DEMO
    + BODY
    + COMMAND_LINE
)
