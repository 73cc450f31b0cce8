"""Image-space metrics: exact for the truth against itself, lower for a render shifted by 1 cm or with its
texture shifted; the ring of cameras sees the whole body; ``avh evaluate`` writes them (a tiny run:
2 cameras, 32-pixel images, 2 poses), against the true surface or, without ground truth, the scans."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from avh.body.motion import MotionOptions, read_motion
from avh.capture.layout import read_capture
from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.primitives import uv_sphere
from avh.model import evaluate
from avh.model.data import MapsSplits, open_dataset
from avh.model.images import ImageEvaluation, pooled, ring, ssim_sum, tally
from avh.model.train import load_model
from avh.model.truth import novel_dataset, novel_poses, truth_dataset
from avh.render.raycast import Surface, render_views, textured
from avh.report.page import comparison_section
from avh.storage import read_json, read_png, write_json
from avh.synthetic.oracle import TruthOracle

MIXAMO = Path(__file__).resolve().parents[1] / "data" / "bvhtoolbox" / "test_freebvh.bvh"


def checked_sphere(roll: int = 0) -> Mesh:
    """A sphere of 30 cm radius in a 16 × 8 check of two colours, the texture rolled ``roll`` texels."""
    sphere = uv_sphere(48, 96, 0.3)
    rows, cols = np.indices((128, 256))
    check = ((rows // 16 + cols // 16) % 2).astype(bool)
    texture = np.where(check[..., None], [200, 60, 40], [30, 90, 180]).astype(np.uint8)
    return Mesh(sphere.vertices, sphere.faces, sphere.uv, sphere.uv_faces, np.roll(texture, roll, axis=1))


def scores(view, truth):
    return pooled([tally(view, truth)])


def moved(surface: Surface, offset) -> Surface:
    return Surface(surface.vertices + np.asarray(offset, np.float32), surface.faces, surface.colour)


def test_the_truth_against_itself_is_exact_and_a_shifted_render_is_not():
    truth = textured(checked_sphere())
    rig = ring(truth, "z", 4, 96)
    view = render_views(truth, rig)
    exact = scores(view, view)
    assert exact.psnr_db == math.inf and exact.ssim == pytest.approx(1.0, abs=1e-12) and exact.iou == 1.0
    assert exact.psnr_inside_db == math.inf
    shifted = scores(render_views(moved(truth, [0.01, 0.0, 0.0]), rig), view)
    assert 10 < shifted.psnr_db < 40 and shifted.ssim < 0.99 and 0.9 < shifted.iou < 0.999
    # inside the intersection the outline's body-against-background pixels do not count
    assert shifted.psnr_db < shifted.psnr_inside_db < math.inf
    farther = scores(render_views(moved(truth, [0.03, 0.0, 0.0]), rig), view)
    assert farther.psnr_db < shifted.psnr_db and farther.ssim < shifted.ssim and farther.iou < shifted.iou


def test_a_shifted_texture_scores_lower_with_the_same_silhouettes():
    truth = render_views(textured(checked_sphere()), rig := ring(textured(checked_sphere()), "z", 4, 96))
    little, more = (scores(render_views(textured(checked_sphere(roll)), rig), truth) for roll in (2, 8))
    assert little.iou == more.iou == 1.0
    assert math.inf > little.psnr_db > more.psnr_db and 1 > little.ssim > more.ssim
    assert little.psnr_inside_db == pytest.approx(little.psnr_db)  # one silhouette: the same pixels


def test_unlit_views_show_the_colour_alone():
    sphere = textured(checked_sphere())
    rig = ring(sphere, "z", 2, 64)
    (lit, mask), (unlit, same) = render_views(sphere, rig), render_views(sphere, rig, lit=False)
    assert np.array_equal(mask, same) and mask.any()
    a, b = np.array([200, 60, 40]) / 255, np.array([30, 90, 180]) / 255
    on = unlit[mask]
    t = np.clip((on - b) @ (a - b) / ((a - b) @ (a - b)), 0, 1)
    assert np.abs(on - (b + t[:, None] * (a - b))).max() < 0.01  # the two colours blended, unshaded
    shade = lit[mask] / on
    assert np.allclose(shade, shade[:, :1], atol=0.01) and 0.24 < shade.min() and shade.max() <= 1 + 1e-6
    assert shade.min() < 0.9  # the light at the camera darkens the sphere's outline


def test_ssim_inside_a_box_is_the_whole_images():
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(0)
    image = rng.random((40, 30, 3)).astype(np.float32)
    other = np.clip(image + rng.normal(0, 0.1, image.shape), 0, 1).astype(np.float32)
    inside = np.zeros((40, 30), bool)
    inside[15:25, 3:12] = True
    _, full = structural_similarity(
        other,
        image,
        data_range=1.0,
        channel_axis=-1,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        full=True,
    )
    assert ssim_sum(other, image, inside) == pytest.approx(full.mean(-1)[inside].sum(), rel=1e-6)


@pytest.fixture(scope="module")
def oracle(tiny_capture, anny_body):
    return TruthOracle(read_capture(tiny_capture[0]), anny_body)


def test_the_ring_sees_the_whole_body_from_every_side(oracle, tiny_capture):
    poses, _ = novel_poses(oracle, read_capture(tiny_capture[0]), 2)
    for pose in poses:
        truth = oracle.surface(pose)
        view = render_views(truth, ring(truth, "z", 8, 64))
        masks = view[1]
        assert not (masks[:, [0, -1]].any() or masks[:, :, [0, -1]].any())  # inside, off the borders
        assert (masks.mean((1, 2)) > 0.08).all()
        widths = masks.any(1).sum(1)  # columns the body covers: a person is wider from the front
        assert widths[0] > 1.3 * widths[2] and widths[4] > 1.3 * widths[6]
        exact = scores(view, view)
        assert exact.psnr_db == math.inf and exact.ssim == pytest.approx(1.0) and exact.iou == 1.0
        shifted = scores(render_views(moved(truth, [0.01, 0.0, 0.0]), ring(truth, "z", 8, 64)), view)
        assert shifted.psnr_db < 30 and shifted.ssim < 0.95 and shifted.iou < 0.99


@pytest.fixture(scope="module")
def tiny_run(tiny_capture, tmp_path_factory):
    """A run trained one epoch on the true maps (16²) of the tiny capture's frames."""
    from avh.model.data import write_dataset
    from avh.model.network import ModelConfig
    from avh.model.train import TrainConfig, TrainStageConfig, run

    capture = read_capture(tiny_capture[0])
    root = tmp_path_factory.mktemp("images")
    train, val = [1, 4, 5], [2]  # the broken frames (1 and 5) train: their true maps are whole
    splits = MapsSplits(truth_dataset(capture, train, 16), truth_dataset(capture, val, 16), train, val)
    write_dataset(root / "dataset", splits)
    index = read_json(root / "dataset" / "dataset.json")
    index.update(capture=str(capture.root), gap=0, body_model="anny", shape=capture.shape.tolist())
    write_json(root / "dataset" / "dataset.json", index)
    config = TrainConfig(epochs=1, batch_size=4, progress=False, tensorboard=False, device="cpu")
    model = ModelConfig(fc=4, latent=16, resolution=16, hidden=16)
    run(TrainStageConfig(root / "dataset", root / "run", model, config))
    return root


def _evaluate(run, dataset=None):
    config = evaluate.EvaluateConfig(
        run, dataset, "cpu", truth_frames=0, novel_poses=0, image_poses=2, image_cameras=2, image_size=32
    )
    result = evaluate.run(config)
    written = read_json(run / "metrics.json")
    assert written["images"] == json.loads(json.dumps(result.images))
    images = ImageEvaluation.from_record(written["images"])
    table = evaluate.report(result).split("image space against the ")[1]
    assert "| poses | model | nearest_frame | mean_maps |" in table
    assert all(f"| {name} ({s.poses}) | " in table for name, s in images.sets.items())
    return images


def _check_scores(images: ImageEvaluation, name: str):
    assert (images.cameras, images.height, images.width) == (2, 32, 24) and images.seconds_per_pose > 0
    for predictor, s in images.sets[name].scores.items():
        assert predictor in ("model", "nearest_frame", "mean_maps")
        assert 5 < s.psnr_db < 60 and 0 < s.ssim < 1 and 0 <= s.iou <= 1
        if predictor != "model":  # a mesh of real maps in the right place (one epoch makes no avatar)
            assert s.iou > 0.8


def test_evaluate_writes_the_image_metrics_against_the_true_surface(tiny_run):
    images = _evaluate(tiny_run / "run")
    assert images.truth == "true surface"
    # the tiny capture stands still: every frame repeats a training pose, so only novel poses are held out
    assert set(images.sets) - {"within_reach", "beyond_reach"} == {"novel"}
    assert images.sets["novel"].poses == 2
    assert sum(images.sets[k].poses for k in ("within_reach", "beyond_reach") if k in images.sets) == 2
    _check_scores(images, "novel")
    picture = read_png(tiny_run / "run" / images.picture)
    assert picture.shape == (32, 4 * 24, 3)


def test_evaluate_compares_the_scans_of_a_capture_without_ground_truth(tiny_run, tiny_capture, tmp_path):
    real = tmp_path / "capture"
    shutil.copytree(tiny_capture[0], real, ignore=shutil.ignore_patterns("ground_truth"))
    dataset = tmp_path / "dataset"
    shutil.copytree(tiny_run / "dataset", dataset)
    index = read_json(dataset / "dataset.json")
    write_json(dataset / "dataset.json", {**index, "capture": str(real)})
    images = _evaluate(tiny_run / "run", dataset)
    assert images.truth == "scans" and set(images.sets) == {"held_out"}
    assert images.sets["held_out"].poses == 2  # frames 0 and 3, away from training (gap 0), whole scans
    _check_scores(images, "held_out")


def test_evaluate_leaves_out_a_held_out_scan_cut_short(tiny_run, tiny_capture, tmp_path, caplog):
    real = tmp_path / "capture"
    shutil.copytree(tiny_capture[0], real, ignore=shutil.ignore_patterns("ground_truth"))
    capture = read_capture(tiny_capture[0])
    cut, whole = capture.broken_frames[0], 3  # the performer stands still: the broken scan fits frame 3
    shutil.rmtree(real / "scans" / f"{whole:06d}")
    shutil.copytree(real / "scans" / f"{cut:06d}", real / "scans" / f"{whole:06d}")
    dataset = tmp_path / "dataset"
    shutil.copytree(tiny_run / "dataset", dataset)
    write_json(dataset / "dataset.json", {**read_json(dataset / "dataset.json"), "capture": str(real)})
    with caplog.at_level("WARNING", logger="avh.evaluate"):
        images = _evaluate(tiny_run / "run", dataset)
    assert images.sets["held_out"].poses == 1  # frame 0 alone
    assert f"{whole:06d}" in caplog.text and "left out of the image metrics" in caplog.text


def test_evaluate_draws_the_novel_poses_from_a_motion_file(
    tiny_run, oracle, anny_body, tiny_capture, tmp_path
):
    run = tiny_run / "run"
    config = evaluate.EvaluateConfig(
        run,
        None,
        "cpu",
        truth_frames=0,
        novel_poses=3,
        novel_motion=MIXAMO,
        image_poses=2,
        image_cameras=2,
        image_size=32,
    )
    result = evaluate.run(config)
    novel = read_json(run / "metrics.json")["novel"]
    assert novel["motion"] == str(MIXAMO) and novel["seed"] is None and novel["poses"] == 3
    assert novel["motion_options"] == {
        "world_up": None,
        "world_front": None,
        "person_id": None,
        "joint_map": None,
    }
    assert f"3 novel poses (of the motion {MIXAMO})" in evaluate.report(result)
    # the clip's own poses, retargeted onto the body, are the ones judged, in maps and in images
    capture = read_capture(tiny_capture[0])
    clip = read_motion(MIXAMO, MotionOptions(), anny_body)
    poses, seed = novel_poses(oracle, capture, 3, motion=clip)
    fresh, _ = novel_poses(oracle, capture, 3)
    assert seed is None and np.abs(poses - fresh).max() > 0.1  # not the built-in actions' poses
    assert np.abs(poses).max(axis=(1, 2)).min() > 0.3  # the dancer's bends, not the rest pose
    truth, _ = novel_dataset(capture, 3, 16, capture.shape, motion=clip, oracle=oracle)
    assert np.allclose(truth.pose.numpy(), poses)
    train = open_dataset(tiny_run / "dataset").train
    expected = evaluate.compare(load_model(run / "best.pt", "cpu"), train, truth)
    for name, metrics in expected.items():
        assert novel["metrics"][name] == pytest.approx(metrics)
    assert ImageEvaluation.from_record(result.images).sets["novel"].poses == 2
    # the report draws the same poses again from the record
    html = comparison_section(run, tiny_run / "dataset", capture.root, 2, novel)
    assert f"2 novel poses (of the motion {MIXAMO})" in html and "<h3>pose 2:" in html
    gone = {**novel, "motion": str(tmp_path / "gone.bvh")}
    html = comparison_section(run, tiny_run / "dataset", capture.root, 2, gone)
    assert "gone.bvh: the novel poses&#x27; motion file is not there any more" in html


def test_evaluate_refuses_a_motion_for_a_capture_without_truth(tiny_run, tiny_capture, tmp_path):
    real = tmp_path / "capture"
    shutil.copytree(tiny_capture[0], real, ignore=shutil.ignore_patterns("ground_truth"))
    dataset = tmp_path / "dataset"
    shutil.copytree(tiny_run / "dataset", dataset)
    write_json(dataset / "dataset.json", {**read_json(dataset / "dataset.json"), "capture": str(real)})
    config = evaluate.EvaluateConfig(tiny_run / "run", dataset, "cpu", novel_motion=MIXAMO)
    with pytest.raises(AvhError, match="test_freebvh.bvh: novel poses are judged against the truth"):
        evaluate.run(config)
