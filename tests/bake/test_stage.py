"""The bake stage on the tiny synthetic capture: outputs, resume, failures, selection, ground truth."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from avh.bake.confidence import QUALITY_THRESHOLD
from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig, run
from avh.capture.layout import read_capture
from avh.dataset import build
from avh.dataset.select import SelectConfig
from avh.errors import AvhError
from avh.model.data import open_dataset

FILES = [
    "texture.png",
    "displacement.exr",
    "confidence.exr",
    "visibility_w.exr",
    "valid.png",
    "stats.json",
    "truth_error.exr",
]


@pytest.fixture(scope="module")
def baked(tiny_capture, tmp_path_factory):
    capture, _ = tiny_capture
    out = tmp_path_factory.mktemp("bake")
    summary = run(BakeStageConfig(capture, out, fits="true", bake=BakeConfig(resolution=64)))
    return capture, out, summary


def test_every_frame_is_baked_with_its_maps_and_stats(baked):
    capture, out, summary = baked
    assert summary.frames == list(range(6)) and summary.fits == "true"
    for frame in summary.frames:
        if frame not in summary.failed:
            folder = out / "frames" / f"{frame:06d}"
            assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)
            stats = json.loads((folder / "stats.json").read_text())
            assert stats["ok"] and 0 < stats["mean_confidence"] < 1 and stats["resolution"] == 64
    assert json.loads((out / "bake.json").read_text())["frames"] == summary.frames


def test_ground_truth_metrics_with_the_true_fits(baked):
    _, out, summary = baked
    metrics = json.loads((out / "metrics.json").read_text())
    good = [f for f in summary.frames if f not in summary.failed]
    assert sorted(int(f) for f in metrics["frames"]) == good
    overall = metrics["overall"]
    # the bake's surface points land on the true clothed surface (the true fits isolate the bake)
    assert overall["surface_error_mean_mm"] < 1.5 and overall["surface_error_p95_mm"] < 5.0
    assert overall["coverage"] > 0.6 and overall["psnr_confident_db"] > 18
    # the error's parts: each below the whole, per region, and the frames' common part and the rest
    assert overall["surface_error_normal_mm"] < overall["surface_error_mean_mm"]
    assert overall["surface_error_tangential_mm"] < overall["surface_error_mean_mm"]
    assert {"surface_error_tangential_mm_arms", "surface_error_normal_mm_legs"} <= set(overall)
    assert 0 < overall["common_tangential_mm"] and 0 < overall["per_frame_normal_mm"]


def test_the_figures_over_the_frames_the_quality_filter_keeps(baked):
    capture, out, summary = baked
    metrics = json.loads((out / "metrics.json").read_text())
    broken = read_capture(capture).broken_frames
    assert broken and not set(broken) & set(metrics["kept_frames"])  # the filter finds the broken frame
    for f in metrics["kept_frames"]:
        stats = json.loads((out / "frames" / f"{f:06d}" / "stats.json").read_text())
        assert stats["mean_confidence"] >= QUALITY_THRESHOLD
    kept = [metrics["frames"][str(f)]["coverage"] for f in metrics["kept_frames"]]
    assert metrics["kept"]["coverage"] == pytest.approx(np.mean(kept))
    assert (
        metrics["kept"]["coverage"] > metrics["overall"]["coverage"] and summary.truth_kept == metrics["kept"]
    )


def test_the_frames_agree_better_with_the_true_fits(baked, tmp_path):
    capture, out, _ = baked
    frames = json.loads((out / "metrics.json").read_text())["kept_frames"][:3]
    true, provided = (
        run(
            BakeStageConfig(
                capture, tmp_path / fits, frames=frames, fits=fits, bake=BakeConfig(resolution=64)
            )
        )
        for fits in ("true", "provided")
    )
    assert true.frame_agreement_db is not None and provided.frame_agreement_db is not None
    assert true.frame_agreement_db > provided.frame_agreement_db + 1


def test_provided_fits_carry_the_fitting_error(baked, tmp_path):
    capture, out, _ = baked
    run(BakeStageConfig(capture, tmp_path, frames=[0], bake=BakeConfig(resolution=64)))
    ours = json.loads((tmp_path / "metrics.json").read_text())["overall"]
    truth = json.loads((out / "metrics.json").read_text())["frames"]["0"]
    assert ours["surface_error_mean_mm"] > truth["surface_error_mean_mm"]


def test_a_rerun_skips_finished_frames(baked):
    capture, out, summary = baked
    stamps = {p: p.stat().st_mtime_ns for p in (out / "frames").rglob("*.exr")}
    again = run(BakeStageConfig(capture, out, fits="true", bake=BakeConfig(resolution=64)))
    assert again.failed == summary.failed
    assert {p: p.stat().st_mtime_ns for p in (out / "frames").rglob("*.exr")} == stamps


def test_a_broken_scan_file_fails_its_frame_and_the_run_goes_on(tiny_capture, tmp_path):
    capture, _ = tiny_capture
    copy = tmp_path / "capture"
    shutil.copytree(capture, copy)
    (copy / "scans" / "000002" / "scan.obj").write_text("v 0 0 0\nf 1 2 3\n")
    summary = run(BakeStageConfig(copy, tmp_path / "bake", frames=[1, 2], bake=BakeConfig(resolution=32)))
    assert list(summary.failed) == [2] and "scan.obj" in summary.failed[2]
    assert (tmp_path / "bake" / "frames" / "000001" / "texture.png").exists()


def test_selected_frames_bake_on_demand_into_a_dataset(tiny_capture, tmp_path):
    capture, _ = tiny_capture
    select = SelectConfig(train=2, val=1, gap=0)
    # the provided fits: the true poses of the tiny capture's first frames are one idle pose
    stage = BakeStageConfig(capture, tmp_path, bake=BakeConfig(resolution=32))
    summary = build.run(build.DatasetStageConfig(stage, select)).bake
    selection = json.loads((tmp_path / "selection.json").read_text())
    assert len(selection["train"]) == 2 and len(selection["val"]) == 1
    baked = sorted(int(p.name) for p in (tmp_path / "frames").iterdir())
    assert baked == summary.frames and len(baked) < 6  # only what the selection asked about
    data = open_dataset(tmp_path)
    assert len(data.train) == 2 and len(data.val) == 1
    item = data.train[0]
    assert item["texture"].shape == (3, 32, 32) and item["pose"].shape == (23, 3)
    np.testing.assert_allclose(
        item["pose"].numpy(),
        json.loads((tmp_path / "dataset.json").read_text())["train"][0]["pose"],
        atol=1e-6,
    )


def test_selected_frames_with_align_pose_make_a_dataset_of_the_aligned_bake(tiny_capture, tmp_path):
    from avh.bake.align import AlignConfig

    capture, _ = tiny_capture
    select = SelectConfig(train=2, val=1, gap=0)
    alignment = AlignConfig(rounds=1, iterations=3, texels=300)
    stage = BakeStageConfig(
        capture, tmp_path, bake=BakeConfig(resolution=32), align="pose", alignment=alignment
    )
    summary = build.run(build.DatasetStageConfig(stage, select)).bake
    assert summary.fits == str(tmp_path / "aligned_fits")
    before, after = (
        json.loads((d / "selection.json").read_text()) for d in (tmp_path / "unaligned", tmp_path)
    )
    assert before == after  # the selection is made once, on the fits given
    assert open_dataset(tmp_path / "unaligned").train_frames == open_dataset(tmp_path).train_frames
    assert (
        sorted(int(p.name) for p in (tmp_path / "frames").iterdir())
        == summary.frames
        == sorted(int(p.name) for p in (tmp_path / "unaligned" / "frames").iterdir())
    )
    aligned = json.loads((tmp_path / "aligned_fits" / "align.json").read_text())["frames"]
    assert sorted(int(f) for f in aligned) == sorted(after["train"] + after["val"])
    dataset = json.loads((tmp_path / "dataset.json").read_text())
    moved = 0.0
    for item in dataset["train"] + dataset["val"]:  # the dataset's poses are the aligned fits'
        fit = json.loads((tmp_path / "aligned_fits" / f"{item['frame']:06d}.json").read_text())
        np.testing.assert_allclose(item["pose"], fit["pose"], atol=1e-6)
        provided = json.loads((capture / "fits" / f"{item['frame']:06d}.json").read_text())
        moved = max(moved, float(np.abs(np.subtract(fit["pose"], provided["pose"])).max()))
    assert moved > 1e-5


def test_unknown_frames_are_an_error(tiny_capture, tmp_path):
    with pytest.raises(AvhError, match="no frame"):
        run(BakeStageConfig(tiny_capture[0], tmp_path, frames=[99], bake=BakeConfig(resolution=32)))


def _linked_copy(capture, to):
    """A copy of the capture whose files are hard links: replace a file (unlink, write) to change it."""
    import os

    shutil.copytree(capture, to, copy_function=os.link)
    return to


def _replace(path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


SMALL = BakeConfig(resolution=16, visibility_rays=4)


def test_a_failed_frame_is_baked_again_once_its_input_changed_or_when_asked(tiny_capture, tmp_path):
    capture = _linked_copy(tiny_capture[0], tmp_path / "capture")
    scan = capture / "scans" / "000000" / "scan.obj"
    good = scan.read_bytes()
    _replace(scan, b"v 0 0 0\nf 1 1 1\n")
    out = tmp_path / "bake"
    config = BakeStageConfig(capture, out, frames=[0], bake=SMALL)
    assert list(run(config).failed) == [0]
    stats = out / "frames" / "000000" / "stats.json"
    stamp = stats.stat().st_mtime_ns
    assert list(run(config).failed) == [0] and stats.stat().st_mtime_ns == stamp  # same input: skipped
    retried = run(BakeStageConfig(capture, out, frames=[0], bake=SMALL, retry_failed=True))
    assert list(retried.failed) == [0] and stats.stat().st_mtime_ns != stamp  # asked: tried again
    _replace(scan, good)
    assert run(config).failed == {} and (out / "frames" / "000000" / "texture.png").is_file()
    fit = capture / "fits" / "000000.json"
    data = json.loads(fit.read_text())
    data["translation"][0] += 0.001
    stamp = stats.stat().st_mtime_ns
    _replace(fit, json.dumps(data).encode())
    assert run(config).failed == {} and stats.stat().st_mtime_ns != stamp  # its fit changed: baked again


def test_a_damaged_frame_record_is_baked_again(tiny_capture, tmp_path):
    config = BakeStageConfig(tiny_capture[0], tmp_path, frames=[0], bake=SMALL)
    run(config)
    stats = tmp_path / "frames" / "000000" / "stats.json"
    stats.write_text('{"ok": tr')
    assert run(config).failed == {} and json.loads(stats.read_text())["ok"]


def test_a_truncated_truth_file_fails_its_frame_not_the_bake(tiny_capture, tmp_path):
    capture = _linked_copy(tiny_capture[0], tmp_path / "capture")
    truth = capture / "ground_truth" / "000001" / "position.exr"
    _replace(truth, truth.read_bytes()[:2000])
    summary = run(BakeStageConfig(capture, tmp_path / "bake", frames=[0, 1], bake=SMALL))
    assert list(summary.failed) == [1] and f"{truth}: not a readable EXR file" in summary.failed[1]
    assert sorted(p.name for p in (tmp_path / "bake" / "frames" / "000001").iterdir()) == ["stats.json"]


def test_a_rerun_with_other_settings_is_refused_and_force_starts_over(tiny_capture, tmp_path):
    capture, _ = tiny_capture
    run(BakeStageConfig(capture, tmp_path, frames=[0], bake=SMALL))
    other = BakeConfig(resolution=32, visibility_rays=4)
    with pytest.raises(AvhError, match=r"other settings \(bake.resolution: 16 → 32\).*--force"):
        run(BakeStageConfig(capture, tmp_path, frames=[0], bake=other))
    stats = json.loads((tmp_path / "frames" / "000000" / "stats.json").read_text())
    assert stats["resolution"] == 16
    run(BakeStageConfig(capture, tmp_path, frames=[2], bake=other, force=True))
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["000002"]  # frame 0 at 16² is gone
    assert json.loads((tmp_path / "bake.json").read_text())["config"]["resolution"] == 32


def _maps_digest(out, frames, resolution):
    import hashlib

    from avh.bake.maps import read_maps

    h = hashlib.sha256()
    for f in frames:
        maps = read_maps(out / "frames" / f"{f:06d}", resolution)
        for key in sorted(maps):
            h.update(np.ascontiguousarray(maps[key]).tobytes())
    return h.hexdigest()[:16]


@pytest.fixture(scope="module")
def aligned(tiny_capture, tmp_path_factory):
    """Frames 0 and 1 baked with ``--align pose`` (one cheap round): the config and its folder."""
    from avh.bake.align import AlignConfig

    capture, _ = tiny_capture
    out = tmp_path_factory.mktemp("aligned")
    config = BakeStageConfig(
        capture,
        out,
        frames=[0, 1],
        align="pose",
        bake=BakeConfig(resolution=64),
        alignment=AlignConfig(rounds=1, iterations=3, texels=500),
    )
    return config, run(config)


def test_align_none_bakes_the_papers_maps_to_the_bit(aligned, tmp_path):
    """``--align none`` is the paper's bake: bit for bit the maps the alignment starts from. (A stored
    digest of them held on one CPU only: the libraries' floating point follows the CPU.)"""
    config, _ = aligned
    run(dataclasses.replace(config, out=tmp_path, align="none"))
    papers = _maps_digest(tmp_path, [0, 1], 64)
    assert papers == _maps_digest(config.out / "unaligned", [0, 1], 64)
    assert papers != _maps_digest(config.out, [0, 1], 64)  # the aligned fits bake other maps


def test_align_pose_bakes_again_with_the_aligned_fits(aligned):
    config, summary = aligned
    out = config.out
    assert summary.fits == str(out / "aligned_fits") and not summary.failed
    aligned_frames = json.loads((out / "aligned_fits" / "align.json").read_text())["frames"]
    assert set(aligned_frames) == {"000000", "000001"}
    assert all(s["energy_after"] <= s["energy_before"] for s in aligned_frames.values())
    assert (out / "unaligned" / "bake.json").is_file() and (out / "aligned_fits" / "shape.json").is_file()
    with pytest.raises(
        AvhError, match="other settings|settings"
    ):  # the folder keeps the aligned bake's settings
        run(dataclasses.replace(config, align="none"))


def test_the_alignment_on_local_workers_is_the_inline_alignment(tiny_capture, tmp_path):
    from avh.bake.align import AlignConfig
    from avh.parallel import ExecutorConfig

    config = BakeStageConfig(
        tiny_capture[0],
        tmp_path / "inline",
        frames=[0, 1, 2],
        align="pose",
        bake=BakeConfig(resolution=32),
        alignment=AlignConfig(rounds=2, iterations=3, texels=300),
    )
    run(config)
    run(dataclasses.replace(config, out=tmp_path / "workers", executor=ExecutorConfig(workers=2)))
    for name in ["align.json", "000000.json", "000001.json", "000002.json"]:
        inline, workers = (
            json.loads((tmp_path / d / "aligned_fits" / name).read_text()) for d in ("inline", "workers")
        )
        assert workers == inline, name
    moved = json.loads((tmp_path / "inline" / "aligned_fits" / "align.json").read_text())["frames"]
    assert all(s["pose_change_deg"] > 0 for s in moved.values())


@pytest.mark.parametrize("neighbours", [0, 2])
def test_the_thickness_reference_is_the_frames_mean_offset_from_the_second_round_on(
    tiny_capture, tmp_path, monkeypatch, neighbours
):
    """Of every frame (``neighbours`` 0), or of each frame's and its closest pose's."""
    from avh.bake import aligned
    from avh.bake.align import AlignConfig, pose_neighbours, thickness_reference

    calls = []

    def recorded(*args, **kwargs):
        out = align_frame(*args, **kwargs)
        calls.append((args[2].pose, args[-1], args[6].kappa, out[2]))  # pose, thickness, κ, offsets
        return out

    align_frame = aligned.align_frame
    monkeypatch.setattr(aligned, "align_frame", recorded)
    config = BakeStageConfig(
        tiny_capture[0],
        tmp_path,
        frames=[0, 1, 2],
        align="pose",
        bake=BakeConfig(resolution=32),
        alignment=AlignConfig(rounds=2, iterations=2, texels=300, neighbours=neighbours),
    )
    run(config)
    first, second = calls[:3], calls[3:]
    assert len(second) == 3 and all(thickness is None for _, thickness, *_ in first)
    near = pose_neighbours(np.stack([pose for pose, *_ in first]), neighbours)
    assert near.shape == (3, neighbours or 3)
    for (_, thickness, *_), group in zip(second, near, strict=True):
        offsets, kappas = [first[i][3] for i in sorted(group)], [first[i][2] for i in sorted(group)]
        expected = thickness_reference(offsets, kappas)
        np.testing.assert_allclose(thickness, expected)
        assert np.isfinite(expected).all(axis=1).mean() > 0.5  # the texels some frame sees


def test_the_alignments_scan_store_reads_each_scan_once_within_its_budget(tiny_capture, monkeypatch):
    from avh.bake import aligned

    capture = read_capture(tiny_capture[0])
    reads = []
    load = aligned.load_scan
    monkeypatch.setattr(aligned, "load_scan", lambda path: reads.append(path) or load(path))
    kept = aligned.ScanStore(capture.scans, 1e12)
    assert kept.get(0) is kept.get(0) and len(reads) == 1 and kept.used > 0
    read_again = aligned.ScanStore(capture.scans, 0)
    read_again.get(0), read_again.get(0)
    assert len(reads) == 3 and not read_again.kept


def test_the_alignment_of_no_frame_aligns_nothing(tiny_capture, tmp_path):
    from avh.bake.align import AlignConfig
    from avh.bake.aligned import align_frames
    from avh.bake.stage import open_bake

    config = BakeStageConfig(tiny_capture[0], tmp_path / "bake", bake=BakeConfig(resolution=32))
    with open_bake(config) as baker:  # every frame failed, say: no reference to make
        assert align_frames(baker, [], AlignConfig(), tmp_path) == {}
    assert json.loads((tmp_path / "align.json").read_text())["frames"] == {}
