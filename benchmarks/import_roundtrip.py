"""The real-data path, measured against the truth: an SMPL motion drives the synthetic performer, its scans
are turned back into the motion's Y-up world and imported with the SMPL fits (`avh capture import`), then
`avh fit` estimates the one shape and refines the poses. The performer's ground truth scores each step.

    .venv/bin/python benchmarks/import_roundtrip.py [--frames 40] [--out /tmp/avh_import]
        [--atlas-res 1024] [--triangles 30000] [--gt-res 128] [--workers 2] [--shape-frames 12] [--rounds 4]

Prints JSON: the imported fits' joint-angle error against the truth (retargeting is shared, so ~0) and
vertex error (anny's default shape, not the performer's), and the vertex error after `avh fit`. The
options after ``--out`` only make a tiny run for the test suite; RESULTS.md is at their defaults
(``--shape-frames`` and ``--rounds``: ``FitConfig``'s).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from avh.body import load_body
from avh.body.motion import MotionOptions
from avh.body.retarget import Y_UP_TO_Z_UP
from avh.body.smpl import SMPL_JOINT_NAMES
from avh.capture import ingest
from avh.capture.layout import frame_name, read_capture
from avh.fit import stage as fit_stage
from avh.fit.refine import FitConfig
from avh.geometry.meshio import load_scan, obj_faces_text, obj_uv_text, write_obj
from avh.parallel import ExecutorConfig
from avh.storage import read_json, write_png
from avh.synthetic import capture as synthetic


def smpl_motion(frames: int, fps: float = 25.0) -> dict[str, np.ndarray]:
    """An AMASS-style SMPL motion: arms swinging down from the T-pose and bending, knees and hips bending,
    the body turning and stepping sideways."""
    t = np.arange(frames) / fps
    poses = np.zeros((frames, 24, 3))
    s = np.sin(2 * np.pi * 0.4 * t)

    def joint(name: str) -> int:
        return SMPL_JOINT_NAMES.index(name)

    poses[:, joint("left_shoulder"), 2] = -0.9 + 0.5 * s
    poses[:, joint("right_shoulder"), 2] = 0.9 + 0.4 * np.cos(2 * np.pi * 0.3 * t)
    poses[:, joint("left_elbow"), 1] = -0.6 * (1 + s) / 2
    poses[:, joint("right_elbow"), 1] = 0.5 * (1 - s) / 2
    for side, phase in (("left", 0.0), ("right", np.pi)):
        bend = 0.5 * (1 - np.cos(2 * np.pi * 0.5 * t + phase)) / 2
        poses[:, joint(f"{side}_hip"), 0] = -bend
        poses[:, joint(f"{side}_knee"), 0] = 1.6 * bend
    poses[:, joint("spine1"), 1] = 0.2 * s
    poses[:, 0, 1] = 0.3 * np.sin(2 * np.pi * 0.2 * t)  # root_orient: turning about the up axis
    trans = np.stack([0.1 * t, 0.9 + 0.0 * t, 0.05 * s], axis=1)
    return {"poses": poses.reshape(frames, 72), "trans": trans, "betas": np.zeros(10), "mocap_framerate": fps}


def user_scans(capture: Path, out: Path) -> None:
    """The capture's scans turned from anny's Z-up world back into the motion's Y-up world, named as a
    studio might name them."""
    cap = read_capture(capture)
    out.mkdir(parents=True, exist_ok=True)
    for f in cap.frames:
        mesh = load_scan(cap.scans[f])
        write_png(out / f"take_{f:05d}.png", mesh.texture, compression=1)
        write_obj(
            out / f"take_{f:05d}.obj",
            mesh.vertices @ Y_UP_TO_Z_UP,
            obj_uv_text(mesh.uv),
            obj_faces_text(mesh.faces, mesh.uv_faces),
            f"take_{f:05d}.png",
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--out", type=Path, default=Path("/tmp/avh_import"))
    parser.add_argument("--atlas-res", type=int, default=1024, help="the scans' texture size")
    parser.add_argument("--triangles", type=int, default=30_000, help="triangles per scan")
    parser.add_argument("--gt-res", type=int, default=128, help="the ground truth's map size")
    parser.add_argument("--workers", type=int, default=2, help="processes for the import and the fits")
    parser.add_argument("--shape-frames", type=int, default=None, help="default: FitConfig's")
    parser.add_argument("--rounds", type=int, default=None, help="default: FitConfig's")
    args = parser.parse_args()
    overrides = {"shape_frames": args.shape_frames, "rounds": args.rounds}
    fit_config = FitConfig(**{k: v for k, v in overrides.items() if v is not None})
    out: Path = args.out
    shutil.rmtree(out, ignore_errors=True)
    body = load_body("anny")
    out.mkdir(parents=True)
    np.savez(out / "motion.npz", **smpl_motion(args.frames))
    clock = time.perf_counter()
    synthetic.run(
        synthetic.SynthConfig(
            out=out / "synth",
            frames=args.frames,
            motion=out / "motion.npz",
            motion_options=MotionOptions(world_up="y"),  # an SMPL-native (Y-up) .npz, not AMASS's Z up
            gt_res=args.gt_res,
            atlas_res=args.atlas_res,
            triangles=args.triangles,
            contact_sheet=False,
            parallel=False,
        )
    )
    synth_seconds = time.perf_counter() - clock
    user_scans(out / "synth", out / "user_scans")
    clock = time.perf_counter()
    config = ingest.ImportConfig(
        out / "user_scans", out / "motion.npz", out / "imported", world_up="y", workers=args.workers
    )
    summary = ingest.run(config, body=body)
    import_seconds = time.perf_counter() - clock
    # the performer's truth lives in the same world (Cᵀ then C): let the fit stage score against it
    shutil.copytree(out / "synth" / "ground_truth", out / "imported" / "ground_truth")
    clock = time.perf_counter()
    local = ExecutorConfig(workers=args.workers)
    fit = fit_stage.run(
        fit_stage.FitStageConfig(out / "imported", out / "fits", executor=local, fit=fit_config)
    )
    fit_seconds = time.perf_counter() - clock
    reference = fit_stage.run(
        fit_stage.FitStageConfig(out / "synth", out / "synth_fits", executor=local, fit=fit_config)
    )
    truth, reference_truth = fit.truth, reference.truth
    imported = read_capture(out / "imported")
    synth = read_capture(out / "synth")
    truth_dir = out / "synth" / "ground_truth" / "fits"
    true_poses = {f: np.asarray(read_json(truth_dir / f"{frame_name(f)}.json")["pose"]) for f in synth.frames}
    pose_error = max(np.abs(imported.fits[f].pose - true_poses[f]).max() for f in imported.frames)
    print(
        json.dumps(
            {
                "frames": len(summary.frames),
                "import_seconds": round(import_seconds, 1),
                "synth_seconds": round(synth_seconds, 1),
                "fit_seconds": round(fit_seconds, 1),
                "imported_pose_max_abs_error_rad": float(pose_error),
                "imported": {k: round(v, 2) for k, v in truth.items() if k.endswith("before")},
                "after_fit": {k: round(v, 2) for k, v in truth.items() if k.endswith("after")},
                "shape_step": fit.shape.get("truth"),
                "reference_synthetic_fits": {k: round(v, 2) for k, v in reference_truth.items()},
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
