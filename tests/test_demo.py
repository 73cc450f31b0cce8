"""``avh demo`` end to end, at a tiny size: every stage runs and hands its output to the next."""

import json
import re
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

import onnx
import trimesh

from avh.config import PRESETS
from avh.demo import DemoConfig, run

TINY_PRESET = {
    "capture": {
        "frames": 40,
        "atlas_res": 256,
        "triangles": 8_000,
        "segment_length": 20,
        "subdivision": 1,
        "broken_every": 40,
        "gt_res": 64,
        "contact_sheet": False,
        "parallel": False,
    },
    "bake": {"resolution": 32},
    "fit": {"shape_frames": 3, "rounds": 2},
    "select": {"train": 4, "val": 2, "gap": 1},
    "model": {
        "fc": 4,
        "latent": 16,
        "resolution": 16,
        "hidden": 32,
        "base": "mean",
        "pose": "local",
        "displacement_frame": "skinned",
    },
    "train": {"epochs": 2, "batch_size": 4, "progress": False, "tensorboard": False, "mirror": True},
    "evaluate": {"image_poses": 2, "image_cameras": 2, "image_size": 32},
}


RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "RESULTS.md"
FLOOR_SECTION = "## The demo test's figures (its floors)"


def recorded_figures() -> dict[str, float]:
    """The figures of the table under ``FLOOR_SECTION`` in benchmarks/RESULTS.md."""
    section = RESULTS.read_text().split(FLOOR_SECTION, 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| ([^|]+?) \| ([-\d.]+) \|$", section, flags=re.MULTILINE)
    return {name: float(value) for name, value in rows}


def dataset_frames(out, split):
    return [item["frame"] for item in json.loads((out / "bake" / "dataset.json").read_text())[split]]


def test_demo_runs_every_stage_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setitem(PRESETS, "tiny", TINY_PRESET)
    # 40 frames hold only the first moves of the range of motion: the tiny take is the actions alone
    summary = asdict(run(DemoConfig(tmp_path, preset="tiny", workers=1, range_of_motion=False)))
    assert summary["frames"] == 40 and summary["train"]["epochs"] == 2
    assert set(summary["evaluation"]) == {"model", "nearest_frame", "mean_maps"}
    truth = json.loads((tmp_path / "run" / "metrics.json").read_text())["truth"]
    assert truth["frames"] and not set(truth["frames"]) & set(dataset_frames(tmp_path, "train"))
    assert summary["evaluation_truth"] == truth["metrics"]
    novel = summary["evaluation_novel"]
    parts = json.loads((tmp_path / "run" / "metrics.json").read_text())["novel"]
    split = [parts[k]["poses"] for k in ("within_reach", "beyond_reach") if k in parts]
    assert sum(split) == parts["poses"] > 0
    measured = {
        "bake texture PSNR, κ ≥ 0.5 (dB)": summary["bake_metrics"]["psnr_confident_db"],
        "bake surface error, mean (mm)": summary["bake_metrics"]["surface_error_mean_mm"],
        "fit vertex error after, mean (mm)": summary["fit"]["truth"]["vertex_error_mean_mm_after"],
        "model on validation, PSNR (dB)": summary["evaluation"]["model"]["psnr_db"],
        "model on validation (mm)": summary["evaluation"]["model"]["displacement_mm"],
        "model on novel poses, PSNR (dB)": novel["model"]["psnr_db"],
        "model on novel poses (mm)": novel["model"]["displacement_mm"],
    }
    print("".join(f"\n| {name} | {value:.2f} |" for name, value in measured.items()))  # for RESULTS (-s)
    recorded = recorded_figures()
    assert set(recorded) == set(measured)
    for name, value in measured.items():  # a 1 dB or 0.2 mm regression fails
        floor = recorded[name] - 1.0 if "PSNR" in name else None
        ceiling = recorded[name] + 0.2 if "(mm)" in name else None
        assert (floor is None or value >= floor) and (ceiling is None or value <= ceiling), (name, value)
    dataset = json.loads((tmp_path / "bake" / "dataset.json").read_text())
    assert len(dataset["train"]) == 4 and len(dataset["val"]) == 2
    assert {"coverage", "surface_error_mean_mm"} <= set(summary["bake_metrics"])
    # the demo aligns: the bake before it is kept, and the report shows both
    assert set(summary["bake_metrics_unaligned"]) == set(summary["bake_metrics"])
    assert "before alignment" in Path(summary["report"]).read_text()
    baked = json.loads((tmp_path / "bake" / "bake.json").read_text())["frames"]
    assert summary["fit"]["frames"] == len(baked) < 40  # only the frames the bake needed were fitted
    fit = summary["fit"]["truth"]
    assert fit["vertex_error_mean_mm_after"] < fit["vertex_error_mean_mm_before"]
    package = {p.name for p in (tmp_path / "avatar").iterdir()}
    assert package == {"avatar.onnx", "body.glb", "avatar.json", "motion.json"}
    clip = json.loads((tmp_path / "avatar" / "motion.json").read_text())
    assert (clip["fps"], clip["frames"], len(clip["pose"][0])) == (25, 40, 23)  # the capture's fits
    model = onnx.load(str(tmp_path / "avatar" / "avatar.onnx"))
    assert model.opset_import[0].version == 15
    assert "MatMul" in {node.op_type for node in model.graph.node}  # the local pose code's per-cell MLP
    for name in ("selected_poses.png", "selection_coverage.png"):
        assert (tmp_path / "figures" / name).stat().st_size > 1000
    animation, train_frames = summary["animation"], dataset_frames(tmp_path, "train")
    assert len(animation["frames"]) == 3 and not set(animation["frames"]) & set(train_frames)
    for mesh, preview in zip(animation["meshes"], animation["previews"], strict=True):
        assert len(trimesh.load(mesh, force="mesh", process=False).faces) > 20_000
        assert Path(preview).stat().st_size > 1000
    page = Path(summary["report"]).read_text()
    sections = (
        "Capture",
        "Fits",
        "Bake",
        "Selection",
        "Training",
        "Evaluation",
        "The avatar against the truth",
        "Animated poses",
        "Real-time package",
    )
    for section in sections:
        assert f"<h2>{section}</h2>" in page
    assert f"<b>{max(m['psnr_db'] for m in novel.values()):.2f}</b>" in page
    assert page.count("<h3>pose ") == 3 and not re.search(r'src="(?!data:)', page)  # self-contained
    stamp = (tmp_path / "run" / "best.pt").stat().st_mtime_ns
    again = asdict(
        run(DemoConfig(tmp_path, preset="tiny", workers=1, range_of_motion=False))
    )  # nothing redone
    assert (tmp_path / "run" / "best.pt").stat().st_mtime_ns == stamp
    assert again["evaluation"] == summary["evaluation"]


def test_demo_command_prints_the_novel_pose_scores(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import avh.demo
    from avh.cli import app

    metrics = {"psnr_db": 28.92, "displacement_mm": 2.75}
    summary = SimpleNamespace(
        seconds={"train": 120.0},
        evaluation_novel={"model": metrics, "mean_maps": metrics},
        report="out/report.html",
    )
    given = []
    monkeypatch.setattr(avh.demo, "run", lambda config: given.append(config) or summary)
    result = CliRunner().invoke(app, ["demo", "--out", str(tmp_path)], catch_exceptions=False)
    assert result.exit_code == 0
    assert given[0].range_of_motion  # the take opens with a range of motion unless --no-range-of-motion
    assert "2.0 min; novel poses against the truth: model 28.92 dB / 2.75 mm, mean_maps" in result.output
    assert "report out/report.html" in result.output
