import base64
import dataclasses
import re

import cv2
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from avh.avatar.synthesize import load_run
from avh.cli import app
from avh.errors import AvhError
from avh.model.data import smooth_maps
from avh.model.evaluate import mean_maps
from avh.model.images import ImageEvaluation, ImageScores, ImageSet
from avh.model.sides import OneSided, Sides
from avh.model.train import run_dataset
from avh.report import page
from avh.report.figures import comparison, training_curves
from avh.report.page import ReportConfig, animation_section, figure, images_part, metrics_table, run
from avh.storage import write_json, write_png


def test_figures_are_inline_pngs_in_rgb_order():
    image = np.zeros((4, 6, 3), np.uint8)
    image[..., 0] = 200  # red
    html = figure(image, "a <red> square")
    data = base64.b64decode(re.search(r'src="data:image/png;base64,([^"]+)"', html).group(1))
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(decoded, image)
    assert "a &lt;red&gt; square" in html


def test_metrics_table_marks_the_best_of_each_column():
    metrics = {
        "model": {"psnr_db": 30.0, "displacement_mm": 2.5, "loss": 1e-3},
        "nearest_frame": {"psnr_db": 29.0, "displacement_mm": 2.4, "loss": 2e-3},
    }
    html = metrics_table(metrics)
    assert "<b>30.00</b>" in html and "<b>2.40</b>" in html
    assert "<b>29.00</b>" not in html and "<b>2.50</b>" not in html
    assert "nearest frame" in html


def test_the_image_metrics_are_a_table_and_a_picture_row(tmp_path):
    scores = {
        "model": ImageScores(psnr_db=24.5, ssim=0.91, iou=0.97),
        "mean_maps": ImageScores(psnr_db=23.0, ssim=0.93, iou=0.96),
    }
    sets = {"novel": ImageSet(4, scores), "held_out": ImageSet(3, scores)}
    write_png(tmp_path / "images.png", np.zeros((32, 96, 3), np.uint8))
    record = dataclasses.asdict(ImageEvaluation("true surface", 8, 32, 24, 1.5, sets, "images.png"))
    html = "".join(images_part(tmp_path, record))
    assert html.index("held-out frames (3)") < html.index("novel poses (4)")  # the table's order
    assert html.count("<b>24.50</b>") == 2 and html.count("<b>0.9300</b>") == 2 and "<b>23.00</b>" not in html
    assert "8 cameras" in html and "24×32 pixels" in html and "the true surface in the pose" in html
    assert html.count("<img") == 1 and "truth | model | nearest frame | mean maps" in html
    with pytest.raises(AvhError, match="metrics.json: not the record avh writes"):
        images_part(tmp_path, {**record, "sets": {"novel": {"poses": 4}}})


def test_training_curves_plot_the_log(tiny_run):
    png = training_curves(tiny_run / "log.csv")
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape[0] > 200 and image.shape[1] > 600


def test_the_true_maps_render_exactly_as_the_truth(tiny_run):
    run = load_run(tiny_run)
    truth = smooth_maps(2, run.resolution, seed=5)

    def oracle(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rows = [int((truth.pose - p).abs().amax((1, 2)).argmin()) for p in pose]
        return truth.texture[rows], truth.displacement[rows]

    flat = smooth_maps(3, run.resolution, seed=9)
    rows = comparison(run, {"oracle": oracle, "mean": mean_maps(flat)}, truth, height=64)
    assert len(rows) == 2
    for renders, maps in rows:
        true, exact, other = renders
        np.testing.assert_array_equal(exact.image, true.image)
        assert exact.displacement_mm == 0 and exact.psnr_db == float("inf")
        assert other.displacement_mm > 0.1 and (other.image != true.image).any()
        assert (true.image != 255).mean() > 0.1  # the body fills the frame
        assert maps[1].image.max() == 255  # outside the layout: white
        inside = truth.valid[0, 0].numpy()
        assert (maps[1].image[inside] == maps[1].image[inside][0]).all()  # zero error everywhere inside
        assert not (maps[2].image[inside] == maps[1].image[inside][0]).all()


def test_report_of_an_unevaluated_run_says_what_to_run(tiny_run, tmp_path):
    page = run(ReportConfig(tiny_run, tmp_path / "r.html")).read_text()
    assert "<h2>Training</h2>" in page and "1 epochs logged" in page
    assert f"run `avh evaluate {tiny_run}`" in page


def test_report_says_what_the_training_poses_show_on_one_side_only(tiny_run, tmp_path, monkeypatch):
    sides = Sides(0.54, [OneSided("lowerarm_l", "lowerarm_r", 1.18, 545)], ["neck_01"])
    found = []
    monkeypatch.setattr(page, "dataset_sides", lambda dataset: found.append(dataset) or sides)
    html = run(ReportConfig(tiny_run, tmp_path / "r.html")).read_text()
    assert found == [run_dataset(tiny_run)]
    assert "<li>lowerarm_l never bends as lowerarm_r does: frame 545&#x27;s lowerarm_r" in html
    assert "<li>held still: neck_01</li>" in html


def test_the_animated_poses_say_how_many_lie_beyond_the_training_poses_reach(tmp_path):
    record = {"poses": {"000000": {}, "000001": {}}, "vertices": 10, "subdivision_levels": 0, "seconds": 1.0}
    within = {"reach": 0.5, "poses": [], "joints": {}}
    write_json(tmp_path / "animate.json", record | {"beyond_reach": within})
    assert "beyond" not in animation_section(tmp_path)
    write_json(tmp_path / "animate.json", record)  # written before avh animate said it
    assert "beyond" not in animation_section(tmp_path)
    beyond = {"reach": 0.5, "poses": ["000001"], "joints": {"upperarm_l": 1}}
    write_json(tmp_path / "animate.json", record | {"beyond_reach": beyond})
    assert (
        "1.0 s. 1 of the 2 poses beyond the training poses&#x27; reach (0.500): there the maps are the "
        "network&#x27;s guess; the joint farthest from the training poses&#x27; bends of it: upperarm_l (1)."
    ) in animation_section(tmp_path)


def test_report_refuses_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(AvhError, match=f"{tmp_path}: not a run folder"):
        run(ReportConfig(tmp_path))


def test_cli_writes_the_report(tiny_run, tmp_path):
    result = CliRunner().invoke(app, ["report", str(tiny_run), "--out", str(tmp_path / "r.html")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r.html").read_text().startswith("<!doctype html>")


def test_the_capture_section_says_where_an_imported_capture_came_from(tiny_capture, tmp_path):
    import shutil

    from avh.capture.ingest import ImportResult
    from avh.report.page import capture_section
    from avh.storage import write_json

    capture = tmp_path / "capture"
    shutil.copytree(tiny_capture[0], capture, ignore=shutil.ignore_patterns("ground_truth"))
    assert "Imported" not in capture_section(capture) and "6 frames" in capture_section(capture)
    imported = ImportResult(
        scans="/studio/take1",
        fits="/studio/smpl",
        body_model="anny",
        world_up="z",
        world_to_capture=np.eye(3).tolist(),
        frames=list(range(6)),
        scans_without_fit=[7],
        fits_without_scan=[],
        converted=6,
        triangles={},
        seconds=1.0,
    )
    write_json(capture / "import.json", dataclasses.asdict(imported))
    page = capture_section(capture)
    expected = "from /studio/take1 and /studio/smpl, world up z; frames skipped for a missing scan or fit: "
    assert expected + "[7]." in page


HOSTILE = "<img src=x onerror=alert(1)>"
"""A name that runs script if a page writes it unescaped."""


def test_table_escapes_every_cell_but_the_reports_own_markup():
    from avh.report.page import Html, table

    html = table(["<th>", "value"], [[HOSTILE, Html("<b>1.00</b>")], ["<b>2</b>", 3]])
    assert HOSTILE not in html and "&lt;img src=x onerror=alert(1)&gt;" in html
    assert "<b>1.00</b>" in html and "<b>2</b>" not in html and "&lt;th&gt;" in html


def test_hostile_names_in_paths_and_reasons_reach_the_page_escaped(tiny_run, tmp_path):
    import json
    import shutil

    from avh.bake.stage import BakeResult
    from avh.storage import write_json

    root = tmp_path / HOSTILE
    config = json.loads((tiny_run / "config.json").read_text())
    dataset, run_dir, avatar = root / "dataset", root / "run", root / f"pkg{HOSTILE}"
    shutil.copytree(config["dataset"], dataset)
    shutil.copytree(tiny_run, run_dir)
    write_json(run_dir / "config.json", {**config, "dataset": str(dataset)})
    failed = {1: f"{root}/scans/000001/scan.obj: <script>alert(2)</script>"}
    bake = BakeResult(str(root), "anny", {}, str(root / "fits"), [0, 1], failed, 0.5, 1.0)
    write_json(dataset / "bake.json", dataclasses.asdict(bake))
    avatar.mkdir()
    (avatar / "avatar.json").write_text(
        json.dumps({"onnx": {"opset": 15}, "body": {"vertices": 1, "influences": 4}})
    )
    (avatar / f"{HOSTILE}.onnx").write_text("")
    page = run(ReportConfig(run_dir, tmp_path / "r.html", avatar=avatar)).read_text()
    assert "<script>" not in page and "<img src=x" not in page and "onerror=alert(1)>" not in page
    assert page.count("&lt;img src=x onerror=alert(1)&gt;") >= 4  # run, dataset, reason, package, file
    assert "&lt;script&gt;alert(2)&lt;/script&gt;" in page


def test_the_bakes_error_maps_show_where_the_error_is(tmp_path):
    from avh.bake.maps import frame_dir, write_truth_error
    from avh.report.page import truth_error_figures

    assert truth_error_figures(tmp_path, [0, 1]) == ""  # no frame measured against a truth
    local = np.full((8, 8, 3), np.nan, np.float32)
    local[2:6, 2:6] = [3.0, 4.0, 1.0]
    write_truth_error(frame_dir(tmp_path, 0), local)
    page = truth_error_figures(tmp_path, [0, 1])
    assert page.count("<img") == 2 and "tangential" in page and "over 1 frames" in page


def test_the_bake_section_shows_the_figures_before_and_after_the_alignment(tmp_path):
    from avh.bake.stage import BakeResult
    from avh.dataset.index import DatasetIndex, Split
    from avh.report.page import bake_section

    def result(psnr: float, mm: float) -> BakeResult:
        truth = {"coverage": 0.73, "psnr_confident_db": psnr, "surface_error_mean_mm": mm}
        truth |= {
            "surface_error_p95_mm": 2 * mm,
            "common_tangential_mm": 1.2,
            "per_frame_tangential_mm": mm / 3,
        }
        kept = truth | {"coverage": 0.76, "psnr_confident_db": psnr + 0.3}
        return BakeResult(str(tmp_path), "anny", {}, "fits", [0, 1], {}, 0.8, 1.0, truth, kept, psnr + 3)

    split = Split([0], np.zeros((1, 23, 3), np.float32))
    index = DatasetIndex(32, 23, split, split)
    alone = bake_section(tmp_path, index, result(25.9, 1.79), None)
    assert "before alignment" not in alone and "25.90" in alone
    both = bake_section(tmp_path, index, result(27.6, 1.43), result(25.9, 1.79))
    assert "before alignment" in both and "alignment)" in both
    assert both.index("25.90") < both.index("27.60")  # before, then aligned
    assert "1.79 / 3.58" in both and "1.20 / 0.48" in both
    assert "kept frames" in both and "76.0%" in both and both.index("26.20") < both.index("27.90")
    assert "agree to (PSNR, dB), before alignment</td><td>28.90" in both and "30.60" in both
