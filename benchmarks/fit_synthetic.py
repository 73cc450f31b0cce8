"""Body fit refinement on a synthetic capture against its ground truth, and what it buys the bake.

    PYTHONPATH=src python benchmarks/fit_synthetic.py --capture CAPTURE --out FIT --bake-out BAKE \
        [--bake-frames 10] [--res 256] [--provided-bake DIR] [--true-bake DIR] [--workers 1]
        [--frames 0,5,9] [--shape-frames 12] [--rounds 4] [--iterations 30]

Refines every frame's fit (``avh fit``; resumes), prints the vertex error of the posed body against the
true posed body (per frame mean and p95 over the vertices; the table gives their means over the frames
and the p95 over the frames of the per-frame means), the joint-angle error and the seconds per frame,
for the good and the broken frames apart. Then bakes ``--bake-frames`` good frames spread over the
capture with the refined fits and prints their ground-truth metrics beside the same frames baked with
the provided and the true fits (read from ``--provided-bake``/``--true-bake`` when given, else baked).
``--frames`` refines only those frames (and bakes only those of the spread that are among them);
``--shape-frames``, ``--rounds`` and ``--iterations`` override ``FitConfig``'s defaults, which RESULTS.md
measured: these are for the test suite's tiny run.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig
from avh.bake.stage import run as bake
from avh.capture.layout import read_capture
from avh.fit import stage as fit
from avh.fit.refine import FitConfig
from avh.fit.stage import shape_frames
from avh.parallel import ExecutorConfig


def _pair(records: list[dict], key: str, digits: int = 2) -> str:
    """'before → after' of a ground-truth figure, means over ``records``."""
    values = [np.mean([r["truth"][f"{key}_{when}"] for r in records]) for when in ("before", "after")]
    return " → ".join(f"{v:.{digits}f}" for v in values)


def _fit_table(summary: dict, broken: set[int]) -> None:
    print(
        "| frames | n | vertex error mean (mm) | vertex p95 (mm) | p95 over frames of the mean (mm) | "
        "joint angle (°) | kept provided | s/frame |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, keep in (("good", lambda f: f not in broken), ("broken", lambda f: f in broken)):
        records = [r for f, r in summary["per_frame"].items() if keep(int(f))]
        if not records:
            continue

        means = {w: [r["truth"][f"vertex_error_mean_mm_{w}"] for r in records] for w in ("before", "after")}
        over_frames = " → ".join(f"{np.percentile(means[w], 95):.2f}" for w in ("before", "after"))
        kept = sum(not r["refined"] for r in records)
        print(
            f"| {name} | {len(records)} | {_pair(records, 'vertex_error_mean_mm')} | "
            f"{_pair(records, 'vertex_error_p95_mm')} | {over_frames} | "
            f"{_pair(records, 'joint_angle_error_deg', 3)} | {kept} | "
            f"{np.mean([r['seconds'] for r in records]):.2f} |"
        )


def _bake_truth(folder: Path, frames: list[int]) -> dict[str, float]:
    stats = [json.loads((folder / "frames" / f"{f:06d}" / "stats.json").read_text())["truth"] for f in frames]
    return {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--capture", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="fit output folder")
    parser.add_argument("--bake-out", type=Path, required=True, help="bake folder for the refined fits")
    parser.add_argument("--bake-frames", type=int, default=10)
    parser.add_argument("--res", type=int, default=256)
    parser.add_argument("--provided-bake", type=Path, default=None)
    parser.add_argument("--true-bake", type=Path, default=None)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--frames", default=None, help="comma-separated frames to refine (default: all)")
    parser.add_argument("--shape-frames", type=int, default=None, help="default: FitConfig's")
    parser.add_argument("--rounds", type=int, default=None, help="default: FitConfig's")
    parser.add_argument("--iterations", type=int, default=None, help="default: FitConfig's")
    args = parser.parse_args()
    capture = read_capture(args.capture)
    chosen = None if args.frames is None else [int(f) for f in args.frames.split(",")]
    overrides = {"shape_frames": args.shape_frames, "rounds": args.rounds, "iterations": args.iterations}
    config = FitConfig(**{k: v for k, v in overrides.items() if v is not None})
    start = time.perf_counter()
    result = fit.run(
        fit.FitStageConfig(
            args.capture, args.out, frames=chosen, executor=ExecutorConfig(workers=args.workers), fit=config
        )
    )
    summary = dataclasses.asdict(result)
    print(f"fit: {args.capture} → {args.out} ({time.perf_counter() - start:.0f} s this run)\n")
    shape = summary["shape"]
    truth = shape["truth"]
    print(
        f"shape from frames {shape['frames']}: rest-pose vertex error "
        f"{truth['rest_vertex_error_mm_before']:.2f} → {truth['rest_vertex_error_mm_after']:.2f} mm, "
        f"{shape['seconds']:.0f} s\n"
    )
    _fit_table(summary, set(capture.broken_frames))
    frames = [f for f in shape_frames(capture, args.bake_frames) if chosen is None or f in chosen]
    bake_config = BakeConfig(resolution=args.res)
    bake(BakeStageConfig(args.capture, args.bake_out, frames, fits=str(args.out), bake=bake_config))
    rows = {"refined": _bake_truth(args.bake_out, frames)}
    for name, folder in (("provided", args.provided_bake), ("true", args.true_bake)):
        if folder is None:
            folder = args.bake_out.with_name(f"{args.bake_out.name}_{name}")
            bake(BakeStageConfig(args.capture, folder, frames, fits=name, bake=bake_config))
        rows[name] = _bake_truth(folder, frames)
    print(f"\nbake of frames {frames} at {args.res}², against the ground truth (means over the frames):\n")
    print("| fits | PSNR κ ≥ 0.5 | PSNR valid | surface error mean / p95 | coverage |")
    print("|---|---|---|---|---|")
    for name in ("provided", "refined", "true"):
        m = rows[name]
        print(
            f"| {name} | {m['psnr_confident_db']:.2f} dB | {m['psnr_valid_db']:.2f} dB | "
            f"{m['surface_error_mean_mm']:.2f} / {m['surface_error_p95_mm']:.2f} mm | "
            f"{m['coverage']:.1%} |"
        )


if __name__ == "__main__":
    main()
