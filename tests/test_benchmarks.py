"""Every benchmark in benchmarks/ once, tiny, as RESULTS.md runs it (``python benchmarks/X.py`` with
``PYTHONPATH=src``, a subprocess): it exits 0 and prints or writes its figures. The benchmarks' extra
dependencies are the ``bench`` extra (scripts/setup.sh installs it); ``blender_bench.py`` needs ``bpy``, which
is not in it (a 374 MB wheel pinning its own numpy): it runs where ``bpy`` imports, or from the folder
that ``AVH_BPY_PATH`` names (``pip install --target DIR bpy``), and skips otherwise."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from avh.capture.layout import read_capture
from viewer.conftest import chromium, node  # noqa: F401 (the viewer's fixtures: skip, or fail in CI)

ROOT = Path(__file__).resolve().parents[1]
TINY_NET = "--device cpu --fc 4 --latent 16 --resolution 16 --hidden 16 --seconds 0.05 --warmup 1".split()
"""train_bench.py's smallest network, each measurement as short as ``timed`` allows."""
PAIR_KEYS = {"bv", "bf", "buv", "buf", "sv", "sf", "suv", "suf", "tex"}
"""What blender_bench.py reads from bake_bench.py's ``--save-pair``."""


def bench(*command: object, env: dict[str, str] | None = None, python: bool = True) -> str:
    """Run ``python benchmarks/SCRIPT ARGS`` (or, ``python=False``, the command as it is) in the repository
    root with ``PYTHONPATH=src``; assert it exits 0; its stdout. One torch thread: on the shared 2-core
    machine two spin against the other processes (a 16² training step took 1 s instead of 11 ms)."""
    args = [str(a) for a in command]
    if python:
        args = [sys.executable, str(ROOT / "benchmarks" / args[0]), *args[1:]]
    paths = [str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])]
    full = {**os.environ, "PYTHONPATH": os.pathsep.join(paths), "OMP_NUM_THREADS": "1", **(env or {})}
    result = subprocess.run(args, cwd=ROOT, env=full, capture_output=True, text=True, timeout=600)
    output = f"{result.stdout[-4000:]}\n{result.stderr[-4000:]}"
    assert result.returncode == 0, f"{args} exited {result.returncode}:\n{output}"
    return result.stdout


def json_documents(text: str) -> list[dict]:
    """The JSON documents printed (one line each or indented), in order; other lines are skipped."""
    decoder, documents, end = json.JSONDecoder(), [], 0
    for start in (m.start() for m in re.finditer(r"^\{", text, re.M)):
        if start >= end:
            document, end = decoder.raw_decode(text, start)
            documents.append(document)
    return documents


def tables(text: str) -> list[list[dict[str, str]]]:
    """The Markdown tables printed: each a list of rows, a row mapping its header's cells to its own."""
    found: list[list[list[str]]] = [[]]
    for line in text.splitlines():
        if line.startswith("|"):
            found[-1].append([cell.strip() for cell in line.strip().strip("|").split("|")])
        elif found[-1]:
            found.append([])
    return [[dict(zip(t[0], row, strict=True)) for row in t[2:]] for t in found if t]


def number(cell: str) -> float:
    """The first number of a cell ("76.4%", "18.5 dB", "12.79 / 25.70 mm", "nan")."""
    match = re.search(r"nan|-?\d+(\.\d+)?", cell)
    assert match, cell
    return float(match.group())


def test_select_bench():
    out = bench("select_bench.py", "--frames", 300, "--train", 10)
    assert re.search(r"^selected 10 train \+ 10 val of 300 frames in \d+\.\d\d s$", out, re.M), out


def check_train_bench(out_dir: Path, stdout: str) -> None:
    results = json.loads((out_dir / "results.json").read_text())
    assert results["device"].startswith("CPU") and results["config"]["fc"] == 4
    [row] = results["rows"]  # off CUDA only fp32 eager runs
    assert row["variant"] == "fp32 eager" and "error" not in row, row
    assert row["train_steps_per_s"] > 0 and row["inference_fps"] > 0 and row["paper_run_min"] > 0
    assert results["params"] > 0
    assert "| fp32 eager |" in (out_dir / "results.md").read_text() and "| fp32 eager |" in stdout


def test_train_bench(tmp_path):
    stdout = bench("train_bench.py", *TINY_NET, "--out", tmp_path)
    check_train_bench(tmp_path, stdout)


def test_gpu_sh_on_cpu(tmp_path):
    """gpu.sh's arguments go to train_bench.py after its own: ``--device cpu`` is its CPU path."""
    env = {"PY": sys.executable, "OUT": str(tmp_path)}
    stdout = bench("bash", ROOT / "benchmarks" / "gpu.sh", *TINY_NET, env=env, python=False)
    check_train_bench(tmp_path, stdout)


@pytest.fixture(scope="module")
def bake_bench_run(tmp_path_factory):
    """bake_bench.py on a tiny figure pair (a quarter of the segments, 256² scan texture) at 64², one run
    per setting, with trimesh's nricp_sumner (needs rtree: the bench extra), saving the pair."""
    pair = tmp_path_factory.mktemp("bake_bench") / "pair.npz"
    args = "--pair figure --density 0.25 --texture 256 --resolution 64 --repeat 1".split()
    return bench("bake_bench.py", *args, "--save-pair", pair), pair


def test_bake_bench(bake_bench_run):
    stdout, pair = bake_bench_run
    assert re.match(r"pair figure: body \d+ vertices \d+ faces; scan \d+ vertices", stdout), stdout
    bakes, ours, with_nricp = json_documents(stdout)
    assert 0 < bakes["layout_coverage"] <= 1 and bakes["peak_rss_mb_bake"] > 0
    for setting in ("bake", "bake_no_registration", "bake_cosine"):
        record = bakes[setting]
        assert len(record["bake_s_all"]) == 1 and record["bake_s_best"] > 0, record
        assert 0 < record["coverage_0.5"] <= 1 and record["transfer_s"] > 0
    registration = with_nricp["registration"]
    assert registration["ours_mean_mm"] < registration["before_mean_mm"]
    assert registration["nricp_sumner_s"] > 0 and math.isfinite(registration["nricp_sumner_mean_mm"])
    assert ours["registration"].items() <= registration.items()
    with np.load(pair) as saved:
        assert set(saved.files) == PAIR_KEYS and saved["tex"].shape == (256, 256, 3)


def bpy_env() -> dict[str, str] | None:
    """How to run blender_bench.py: here where bpy imports; else with ``PYTHONPATH=$AVH_BPY_PATH``."""
    if importlib.util.find_spec("bpy") is not None:
        return {}
    folder = os.environ.get("AVH_BPY_PATH")
    if folder is None:
        return None
    assert (Path(folder) / "bpy").is_dir(), f"AVH_BPY_PATH={folder} holds no bpy"
    return {"PYTHONPATH": folder}  # bpy's own numpy first; the script needs nothing of avh


def test_blender_bench(bake_bench_run):
    """Its logic is all bpy's (the pair it reads is checked in test_bake_bench)."""
    env = bpy_env()
    if env is None:
        pytest.skip(
            "bpy is not installed: it is not in the bench extra (a 374 MB wheel pinning its own numpy); "
            "`pip install --target DIR bpy`, then AVH_BPY_PATH=DIR runs blender_bench.py here"
        )
    script = ROOT / "benchmarks" / "blender_bench.py"
    command = [sys.executable, script, bake_bench_run[1], "--resolution", 64, "--repeat", 1]
    [result] = json_documents(bench(*command, env=env, python=False))
    assert result["resolution"] == 64 and len(result["emit_s_all"]) == len(result["position_s_all"]) == 1
    assert result["baked_texels"] > 0 and result["baked_inside_scan_box"] > 0.9


def test_synth_bench(tmp_path):
    args = "--frames 2 --atlas-res 256 --triangles 8000 --gt-res 32".split()
    stdout = bench("synth_bench.py", *args, "--keep", tmp_path / "capture")
    pattern = r"^frames 2, inline: [\d.]+ s, [\d.]+ s/frame amortised \([\d.]+ CPU s/frame\), [\d.]+ MB/frame"
    assert re.search(pattern, stdout, re.M), stdout
    assert re.search(r"^  setup [\d.]+, .*, total [\d.]+$", stdout, re.M), stdout
    assert read_capture(tmp_path / "capture").frames == [0, 1]


@pytest.fixture(scope="module")
def bake_synthetic_run(tiny_capture, tmp_path_factory):
    """bake_synthetic.py on the tiny capture: frame 0 at 32², four ways."""
    out = tmp_path_factory.mktemp("bake_synthetic")
    args = ["--capture", tiny_capture[0], "--bake-every", 6, "--res", 32, "--out", out]
    return bench("bake_synthetic.py", *args), out


def test_bake_synthetic(bake_synthetic_run):
    stdout, out = bake_synthetic_run
    assert "baking frames [0] at 32²" in stdout
    [rows] = tables(stdout)
    assert [(r["fits"], r["visibility"]) for r in rows] == [
        (fits, visibility) for fits in ("provided", "true") for visibility in ("uniform", "cosine")
    ]
    for row in rows:
        assert 0 < number(row["coverage κ ≥ 0.5"]) <= 100 and number(row["PSNR κ ≥ 0.5"]) > 10, row
    error = {r["fits"]: number(r["surface mean / p95"]) for r in rows if r["visibility"] == "uniform"}
    assert error["true"] < error["provided"]  # the provided fits are perturbed
    assert (out / "true_cosine" / "metrics.json").is_file()


def test_bake_images(bake_synthetic_run):
    """The true fits' bake and the provided (perturbed) fits' against the truth, in image space."""
    _, out = bake_synthetic_run
    [rows] = tables(bench("bake_images.py", out / "true_uniform", out / "provided_uniform", "--height", 96))
    true, provided = rows
    assert (true["fits"], provided["fits"], true["frames"]) == ("true", "provided", "1")
    assert number(true["IoU"]) > 0.9 and number(true["PSNR inside (dB)"]) > 15
    assert number(true["IoU"]) > number(provided["IoU"])  # the provided pose is off
    [[mean]] = tables(bench("bake_images.py", out / "true_uniform", "--height", 96, "--texture", "mean"))
    assert mean["PSNR inside (dB)"] == true["PSNR inside (dB)"]  # one frame: its mean is itself


def test_bake_images_leaves_out_the_frames_the_quality_filter_drops(bake_synthetic_run, tmp_path):
    _, out = bake_synthetic_run
    shutil.copytree(out / "true_uniform", tmp_path / "bake")
    [stats] = (tmp_path / "bake" / "frames").glob("*/stats.json")
    stats.write_text(json.dumps(json.loads(stats.read_text()) | {"mean_confidence": 0.2}))  # a broken scan
    [[kept]], [[good]] = (
        tables(
            bench(
                "bake_images.py", tmp_path / "bake", "--height", 32, "--frames", frames, "--texture", "mean"
            )
        )
        for frames in ("kept", "good")
    )
    assert (kept["frames"], kept["SSIM"], good["frames"]) == ("0", "", "1") and number(good["SSIM"]) > 0


def test_error_sources(tiny_capture, tmp_path):
    """Frame 0 at 32², the provided fits standing in for refined ones: five bakes, one row each."""
    capture = tiny_capture[0]
    args = ["--capture", capture, "--fits", capture / "fits", "--frames", 0, "--res", 32, "--out", tmp_path]
    [rows] = tables(bench("error_sources.py", *args))
    assert len(rows) == 5 and rows[0]["fits"] == "true fits (sampling)"
    error = {r["fits"]: number(r["surface mean"]) for r in rows}
    assert error["true fits (sampling)"] < error["refined fits (today)"]  # the provided fits are perturbed


def test_align_bench(tiny_capture, tmp_path):
    args = ["--capture", tiny_capture[0], "--frames", "0,1", "--res", 32, "--rounds", 1, "--repeat", 2]
    [rows] = tables(bench("align_bench.py", *args, "--out", tmp_path))
    assert rows[0]["frames"] == "2" and rows[0]["workers"] == "1" and number(rows[0]["s per frame"]) > 0
    assert all((tmp_path / f"aligned_fits{k}" / "align.json").is_file() for k in (0, 1))


def test_local_reach(tiny_capture, tmp_path):
    """Training on the tiny capture's first two frames: all of its novel poses lie beyond their reach."""
    from avh.dataset.index import DatasetIndex, Split, write_index
    from avh.model.truth import true_poses

    capture = tiny_capture[0]
    poses = true_poses(read_capture(capture))
    split = {
        name: Split(frames, np.stack([poses[f] for f in frames]))
        for name, frames in (("t", [0, 1]), ("v", [2]))
    }
    write_index(tmp_path, DatasetIndex(16, 23, split["t"], split["v"]))
    out = bench("local_reach.py", "--capture", capture, "--dataset", tmp_path, "--poses", 4)
    assert re.search(r"^4 novel poses, 4 beyond the reach", out, re.M), out
    assert re.search(r"^poses beyond the reach: \d+% of", out, re.M) and "per group: thigh_l" in out, out


def test_fit_synthetic(tiny_capture, bake_synthetic_run, tmp_path):
    """One good and one broken frame, one round of 5 iterations; the provided fits' bake of frame 0 is
    bake_synthetic's, the true fits' is baked."""
    capture = read_capture(tiny_capture[0])
    good = [f for f in capture.frames if f not in capture.broken_frames]
    frames = f"{good[0]},{capture.broken_frames[0]}"
    args = ["--capture", tiny_capture[0], "--out", tmp_path / "fit", "--bake-out", tmp_path / "bake"]
    args += ["--provided-bake", bake_synthetic_run[1] / "provided_uniform", "--bake-frames", 1, "--res", 32]
    args += ["--frames", frames, "--shape-frames", 2, "--rounds", 1, "--iterations", 5]
    stdout = bench("fit_synthetic.py", *args)
    shape = r"^shape from frames \[\d+, \d+\]: rest-pose vertex error [\d.]+ → [\d.]+ mm"
    assert re.search(shape, stdout, re.M), stdout
    fit, baked = tables(stdout)
    assert [(r["frames"], r["n"]) for r in fit] == [("good", "1"), ("broken", "1")]
    before, after = (float(v) for v in fit[0]["vertex error mean (mm)"].split(" → "))
    assert after < before
    assert f"bake of frames [{good[0]}] at 32²" in stdout
    error = {r["fits"]: number(r["surface error mean / p95"]) for r in baked}
    assert list(error) == ["provided", "refined", "true"] and error["refined"] < error["provided"]
    assert (tmp_path / "bake_true" / "metrics.json").is_file()


def test_import_roundtrip(tmp_path):
    args = "--frames 2 --atlas-res 256 --triangles 8000 --gt-res 32 --workers 1 --shape-frames 2 --rounds 1"
    [result] = json_documents(bench("import_roundtrip.py", *args.split(), "--out", tmp_path / "import"))
    assert result["frames"] == 2 and result["imported_pose_max_abs_error_rad"] < 1e-6
    before = result["imported"]["vertex_error_mean_mm_before"]
    assert result["after_fit"]["vertex_error_mean_mm_after"] < before
    reference = result["reference_synthetic_fits"]
    assert reference["vertex_error_mean_mm_after"] < reference["vertex_error_mean_mm_before"]


def test_bvh_read():
    [result] = json_documents(bench("bvh_read.py", "--frames", "20", "--repeat", "1"))
    assert result["frames"] == 20 and 0 < result["read_s"] <= result["read_and_retarget_s"]


def test_large_scan(tmp_path):
    """A 20 k-triangle scan at 64² (the benchmark's numbers are at 1.1 M and 1024²)."""
    args = ["--triangles", 20_000, "--resolution", 64, "--texture", 64, "--out", tmp_path / "large"]
    [result] = json_documents(bench("large_scan.py", *args))
    assert result["triangles"] == {"obj": 19_880, "ply": 19_880}
    assert set(result["obj"]) == {"read_obj", "read_trimesh", "import", "bake"} and set(result["ply"]) == {
        "import",
        "bake",
    }
    for fmt in ("obj", "ply"):
        for record in result[fmt].values():
            assert record["seconds"] > 0 and record["peak_rss_mb"] >= record["rss_before_mb"] > 0
        assert result[fmt]["bake"]["coverage_0.5"] > 0.5, fmt  # the scan is baked, not merely read


def test_train_synthetic(tiny_capture, tmp_path):
    """The true fits (refining on demand is fit_synthetic's), the mean base, one epoch at 32²."""
    args = ["--capture", tiny_capture[0], "--out", tmp_path, "--fits", "true", "--train", 2, "--val", 1]
    args += ["--gap", 0, "--epochs", 1, "--bases", "mean", "--workers", 1, "--bake-res", 32]
    args += ["--model-res", 32, "--truth-frames", 1, "--novel-poses", 2, "--image-poses", 0]
    stdout = bench("train_synthetic.py", *args)
    assert re.search(r"^fit/bake/selection: \d+ s \(2 \+ 1 frames, gap 0, true fits\)$", stdout, re.M)
    [rows] = tables(stdout)
    assert [(r["run"], r["best epoch"], r["predictor"]) for r in rows] == [
        ("mean", "1", p) for p in ("model", "nearest_frame", "mean_maps")
    ]
    for row in rows:
        assert number(row["val PSNR (dB)"]) > 10 and number(row["novel PSNR (dB)"]) > 10, row
        assert 0 < number(row["novel mm"]) < 100
    assert (tmp_path / "run_mean_2_true" / "metrics.json").is_file()


@pytest.fixture(scope="module")
def tiny_run(tiny_capture, tmp_path_factory) -> Path:
    """A run of train_synthetic.py at 32², one epoch, for the benchmarks that judge a run."""
    out = tmp_path_factory.mktemp("tiny_run")
    args = ["--capture", tiny_capture[0], "--out", out, "--fits", "true", "--train", 2, "--val", 1]
    args += ["--gap", 0, "--epochs", 1, "--bases", "mean", "--workers", 1, "--bake-res", 32]
    args += ["--model-res", 32, "--truth-frames", 0, "--novel-poses", 0, "--image-poses", 0]
    bench("train_synthetic.py", *args)
    return out / "run_mean_2_true"


def test_novel_sets(tiny_run):
    """The run judged on its novel poses and a real motion's, five predictors each."""
    motion = ROOT / "tests" / "data" / "bvhtoolbox" / "test_freebvh.bvh"
    stdout = bench("novel_sets.py", tiny_run, "--motion", motion, "--poses", 2)
    [rows] = tables(stdout)
    assert rows[0]["poses"] == "novel (2)" and rows[-1]["poses"] == "test_freebvh.bvh", rows
    for row in rows:
        for name in ("model", "mean, root", "mean, skinned", "nearest, root", "nearest, skinned"):
            psnr, mm = (number(v) for v in row[name].split(" / "))
            assert 10 < psnr < 60 and 0 < mm < 100, row


def test_image_ceiling(tiny_run):
    """The run's predictors and the true maps at two resolutions, rendered on its novel poses."""
    args = ["--resolutions", "16,32", "--poses", 2, "--cameras", 2, "--height", 32]
    stdout = bench("image_ceiling.py", tiny_run, *args)
    [rows] = tables(stdout)
    names = [r["predictor"] for r in rows]
    assert names == [
        "model, 32²",
        "nearest_frame, 32²",
        "mean_maps, 32²",
        "true maps, 32²",
        "model texture, true displacement, 32²",
        "true texture, model displacement, 32²",
        "mean_maps texture, true displacement, 32²",
        "true texture, mean_maps displacement, 32²",
        "true maps, 16²",
    ]
    cells = {r["predictor"]: [number(v) for v in r["novel (2)"].split(" / ")] for r in rows}
    true_iou = cells["true maps, 32²"][3]  # the silhouettes are the displacement's
    assert cells["model texture, true displacement, 32²"][3] == true_iou
    assert cells["true texture, model displacement, 32²"][3] == cells["model, 32²"][3]
    for row in rows:
        psnr, inside, ssim, iou = (number(v) for v in row["novel (2)"].split(" / "))
        assert 5 < psnr < 80 and 5 < inside < 80 and 0 < ssim <= 1 and 0.5 < iou <= 1, row


def test_displacement_split(tiny_run):
    """The run's displacement error on its novel poses, whole and split along the posed body's normal."""
    stdout = bench("displacement_split.py", tiny_run, "--poses", 2, "--train-frames", 2)
    split, regions, training = tables(stdout)
    predictors = ["model", "nearest_frame", "mean_maps"]
    assert [r["predictor"] for r in split if r["poses"] == "novel (2)"] == predictors
    for row in split:
        whole, along, across = (number(row[k]) for k in ("whole (mm)", "along the normal", "tangential"))
        assert 0 < max(along, across) <= whole <= along + across < 100, row  # the triangle's sides
    assert [r["predictor"] for r in regions] == predictors
    assert all(0 <= number(v) < 100 for r in regions for k, v in r.items() if k != "predictor")
    rows = {r["maps"]: r for r in training}
    assert list(rows) == ["the bake's own maps", *predictors]
    own = rows.pop("the bake's own maps")
    assert rows["nearest_frame"] == {**own, "maps": "nearest_frame"}  # a training frame's nearest is itself
    for row in rows.values():
        assert 0 < number(row["whole (mm)"]) < 100, row


def test_cluster_bench(tiny_capture, tmp_path):
    """Three frames of the tiny capture at 32² on LocalClusters of 1 and 2 workers."""
    pytest.importorskip("distributed")
    args = ["--capture", tiny_capture[0], "--out", tmp_path, "--frames", 3, "--res", 32, "--workers", "1,2"]
    stdout = bench("cluster_bench.py", *args)
    assert "baking 3 frames at 32²" in stdout
    [rows] = tables(stdout)
    assert [r["cluster"] for r in rows] == ["local:1", "local:2"]
    assert rows[0]["speed-up over local:1"] == "1.00×" and number(rows[1]["speed-up over local:1"]) > 0
    for row in rows:
        assert 0.1 < number(row["peak RSS per worker (GB)"]) < 8  # a worker's, not the sampler's zero
    assert rows[0]["failed frames"] == rows[1]["failed frames"]
    for n in (1, 2):
        assert (tmp_path / f"bake_local{n}" / "bake.json").is_file()


@pytest.mark.usefixtures("chromium")
def test_viewer_bench():
    stdout = bench("viewer_bench.py", "--configs", "cpu", "--runs", 2, "--seconds", 0.5)
    assert re.search(r"^cpu: package written in [\d.]+ s \(avatar\.onnx [\d.]+ MB\)$", stdout, re.M), stdout
    match = re.search(
        r"256² maps: inference median ([\d.]+) ms .* vs ([\d.]+) ms .* in Python onnxruntime .* 2 runs each; "
        r"frame rate ([\d.]+) fps still, ([\d.]+) fps playing",
        stdout,
    )
    assert match and all(float(v) > 0 for v in match.groups()), stdout


def test_every_benchmark_has_a_smoke_test():
    """A new benchmark gets its run here too, so that none rots unrun."""
    source = Path(__file__).read_text()
    scripts = sorted(p.name for p in (ROOT / "benchmarks").iterdir() if p.suffix in (".py", ".sh"))
    assert [name for name in scripts if f'"{name}"' not in source] == []
