"""``avh animate`` on a tiny run: the files it writes, and one-line errors that name the bad file."""

import json
import re
import sys

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from avh.body.fit import FrameFit
from avh.capture.layout import write_fit
from avh.cli import app, main
from avh.errors import AvhError


def _avh(*args):
    result = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


def _pose_file(path, joints=23):
    write_fit(path, FrameFit(np.zeros((joints, 3)), np.zeros(3), np.zeros(3)))
    return path


def test_animate_writes_a_mesh_maps_and_a_preview_per_pose(tmp_path, anny_run, tiny_capture):
    capture, _ = tiny_capture
    out = tmp_path / "glb"
    assert "6 avatars" in _avh("animate", anny_run, "--poses", capture / "fits", "--out", out, "--preview")
    summary = json.loads((out / "animate.json").read_text())
    assert list(summary["poses"]) == [f"{f:06d}" for f in range(6)]  # shape.json and easymocap/ left out
    assert summary["subdivision_levels"] == 0 and summary["resolution"] == 16
    for name in summary["poses"]:
        mesh = trimesh.load(out / f"{name}.glb", force="mesh", process=False)
        assert len(mesh.faces) == summary["faces"]
        assert {p.name for p in (out / "maps" / name).iterdir()} == {"texture.png", "displacement.exr"}
        assert (out / "previews" / f"{name}.png").stat().st_size > 1000

    one = _pose_file(tmp_path / "wave.json")
    _avh("animate", anny_run, "--poses", one, "--out", tmp_path / "obj", "--format", "obj", "--subdivide", 1)
    assert {p.name for p in (tmp_path / "obj").iterdir()} == {
        "wave.obj",
        "wave.mtl",
        "wave.png",
        "maps",
        "animate.json",
    }
    assert json.loads((tmp_path / "obj" / "animate.json").read_text())["subdivision_levels"] == 1


def test_animate_says_which_poses_lie_beyond_the_training_poses_reach(tmp_path, anny_run):
    # The run trained on four random poses (±0.8 rad a value); every value at 3 rad is far beyond them.
    _pose_file(tmp_path / "poses" / "000000.json")
    far = np.zeros((23, 3))
    far[:, 0] = 3.0
    far[15] = 3.0  # upperarm_l: three values 3 rad, so farthest from the training poses' bends of it
    write_fit(tmp_path / "poses" / "000001.json", FrameFit(far, np.zeros(3), np.zeros(3)))
    printed = _avh("animate", anny_run, "--poses", tmp_path / "poses", "--out", tmp_path / "out")
    beyond = json.loads((tmp_path / "out" / "animate.json").read_text())["beyond_reach"]
    assert beyond["poses"] == ["000001"] and beyond["joints"] == {"upperarm_l": 1}
    assert f"1 of the 2 poses beyond the training poses' reach ({beyond['reach']:.3f}): there" in printed
    assert "the joint farthest from the training poses' bends of it: upperarm_l (1)" in printed


@pytest.mark.parametrize("container", ["mp4", "webm"])
def test_animate_renders_every_pose_into_a_video_with_one_camera(tmp_path, anny_run, tiny_capture, container):
    import cv2

    capture, _ = tiny_capture
    out = tmp_path / container
    _avh("animate", anny_run, "--poses", capture / "fits", "--out", out, "--video", container, "--fps", 10)
    summary = json.loads((out / "animate.json").read_text())
    assert summary["video"] == str(out / f"animation.{container}")
    video = cv2.VideoCapture(summary["video"])
    frames = []
    while (frame := video.read())[0]:
        frames.append(frame[1].astype(np.int16))
    assert video.get(cv2.CAP_PROP_FPS) == 10
    assert len(frames) == 6 and frames[0].shape == (384, 230, 3)
    for frame in frames:
        body = (frame < 200).any(axis=2)  # white background
        assert 0.05 < body.mean() < 0.6
        rows, cols = np.nonzero(body)
        assert rows.min() > 2 and rows.max() < 381 and cols.min() > 2 and cols.max() < 227  # all in frame
    assert np.abs(frames[0] - frames[3]).max() > 50  # the pose changes, the camera does not follow it


def test_video_writer_refuses_what_it_cannot_write(tmp_path):
    from avh.render.video import video_writer

    with pytest.raises(AvhError, match=r"a\.avi: a video must be \.mp4 or \.webm"):
        with video_writer(tmp_path / "a.avi", 25, 64, 96):
            pass
    with pytest.raises(AvhError, match=r"frame of shape \(96, 64\), the video is \(96, 64, 3\)"):
        with video_writer(tmp_path / "b.mp4", 25, 64, 96) as write:
            write(np.zeros((96, 64, 3), np.uint8))
            write(np.zeros((96, 64), np.uint8))
    assert list(tmp_path.iterdir()) == []  # a failed video leaves no file


@pytest.mark.parametrize(
    "case, message",
    [
        ("joints", r"bad\.json: 'pose' has 3 joints, the run's body 23"),
        ("missing", r"nowhere\.json: pose file or folder not found"),
        ("empty", r"empty: no fit files \(NNNNNN\.json\) in the folder"),
        ("run", r"norun: run folder not found"),
        ("format", r"--format: must be one of glb, obj, got 'fbx'"),
        ("video", r"--video: must be one of mp4, webm, got 'gif'"),
    ],
)
def test_bad_input_names_the_file(tmp_path, anny_run, case, message):
    (tmp_path / "empty").mkdir()
    poses = {
        "joints": _pose_file(tmp_path / "bad.json", joints=3),
        "missing": tmp_path / "nowhere.json",
        "empty": tmp_path / "empty",
    }.get(case, _pose_file(tmp_path / "ok.json"))
    run = tmp_path / "norun" if case == "run" else anny_run
    extra = {"format": ["--format", "fbx"], "video": ["--video", "gif"]}.get(case, [])
    result = CliRunner().invoke(
        app, ["animate", str(run), "--poses", str(poses), "--out", str(tmp_path / "o"), *extra]
    )
    assert result.exit_code == 2 and re.fullmatch(f"avh: error: .*{message}.*\n", result.stderr), (
        result.stderr
    )


def test_error_is_one_line(tmp_path, anny_run, monkeypatch, capsys):
    bad = _pose_file(tmp_path / "bad.json", joints=3)
    monkeypatch.setattr(sys, "argv", ["avh", "animate", str(anny_run), "--poses", str(bad), "--out", "o"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("avh: error:") and "bad.json" in err and "\n" not in err


def test_an_smpl_motion_drives_the_avatar(tmp_path, anny_run, anny_body):
    from avh.avatar.animate import motion_fits
    from avh.body.motion import Motion, MotionOptions, read_motion, write_easymocap
    from avh.body.retarget import retarget_motion

    y_up = MotionOptions(world_up="y")  # SMPL's own axes; EasyMocap's default world is Z up
    poses = np.zeros((5, 23, 3))
    poses[:, 17, 2] = np.linspace(0.0, 1.2, 5)  # the left elbow bends
    motion = Motion(poses, np.zeros((5, 3)), np.tile([0.1, 0.9, 0.0], (5, 1)), None, 30.0, "origin")
    write_easymocap(tmp_path / "mocap", motion)
    fits = motion_fits(read_motion(tmp_path / "mocap", y_up), anny_body, every=2, limit=2)
    expected = retarget_motion(read_motion(tmp_path / "mocap", y_up), anny_body)
    assert list(fits) == ["000000", "000002"]
    for name, fit in fits.items():
        f = int(name)
        np.testing.assert_allclose(fit.pose, expected.poses[f])
        np.testing.assert_allclose(fit.translation, expected.translation[f])
    assert not np.allclose(fits["000000"].pose, 0.0)  # SMPL's T-pose is not anny's A-pose rest
    with pytest.raises(AvhError, match="at least 1"):
        motion_fits(read_motion(tmp_path / "mocap", y_up), anny_body, every=0)

    out = tmp_path / "out"
    printed = _avh(
        "animate",
        anny_run,
        "--motion",
        tmp_path / "mocap",
        "--world-up",
        "y",
        "--every",
        2,
        "--out",
        out,
        "--video",
        "mp4",
    )
    assert "3 avatars" in printed
    assert json.loads((out / "animate.json").read_text())["config"]["fps"] == 15.0  # 30 fps, every 2nd
    assert sorted(p.name for p in out.glob("*.glb")) == ["000000.glb", "000002.glb", "000004.glb"]
    result = CliRunner().invoke(app, ["animate", str(anny_run), "--out", str(out)])
    assert result.exit_code == 2 and "either poses (--poses) or a motion (--motion)" in result.stderr
