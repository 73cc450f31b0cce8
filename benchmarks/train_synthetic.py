"""The network against its baselines on the synthetic performer: select and bake the frames (or reuse a
bake folder), train one run per output base, evaluate each on the validation frames and against the
ground truth of held-out frames. Prints one table row per predictor and run.

    PYTHONPATH=src python benchmarks/train_synthetic.py --capture CAPTURE [--fits provided|true|refined]
        [--train 60 --val 10 --gap 3] [--epochs N] [--bases constant,mean] [--out DIR]
        [--bake-res 256] [--model-res 128] [--truth-frames 48] [--novel-poses 48] [--image-poses 16]

Defaults are the ``cpu`` preset's (256² bake, 128² network, fc 16, latent 128, 150 epochs, fits refined
on demand as in the demo) and ``avh evaluate``'s (48 held-out frames, 48 novel poses, 16 + 16 poses in
image space: in each run's ``metrics.json``, not in the table).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig
from avh.config import PRESETS, stage_config
from avh.dataset import build
from avh.dataset.select import SelectConfig
from avh.fit.refine import FitConfig
from avh.fit.stage import RefinedFits
from avh.model import evaluate, train
from avh.model.network import ModelConfig
from avh.parallel import ExecutorConfig


def main() -> None:
    select = PRESETS["cpu"]["select"]
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--capture", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/train_synthetic"))
    parser.add_argument(
        "--fits",
        choices=("provided", "true", "refined"),
        default="refined",
        help="bake with the provided, the true or the refined fits (refined on demand)",
    )
    parser.add_argument("--train", type=int, default=select["train"])
    parser.add_argument("--val", type=int, default=select["val"])
    parser.add_argument("--gap", type=int, default=select["gap"])
    parser.add_argument("--epochs", type=int, default=None, help="default: the cpu preset's")
    parser.add_argument("--bases", default="constant,mean")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--bake-res", type=int, default=None, help="default: the cpu preset's")
    parser.add_argument("--model-res", type=int, default=None, help="default: the cpu preset's")
    parser.add_argument("--truth-frames", type=int, default=None, help="default: avh evaluate's")
    parser.add_argument("--novel-poses", type=int, default=None, help="default: avh evaluate's")
    parser.add_argument("--image-poses", type=int, default=None, help="default: avh evaluate's")
    args = parser.parse_args()

    bake = args.out / f"bake_{args.fits}_{args.train}"
    start = time.perf_counter()
    selection = SelectConfig(train=args.train, val=args.val, gap=args.gap)
    refined = args.fits == "refined"
    fits = (
        RefinedFits(args.capture, args.out / "fits", stage_config(FitConfig, "fit", "cpu"))
        if refined
        else None
    )
    stage = BakeStageConfig(
        args.capture,
        bake,
        fits="provided" if refined else args.fits,
        executor=ExecutorConfig(workers=args.workers),
        bake=stage_config(BakeConfig, "bake", "cpu", resolution=args.bake_res),
    )
    build.run(build.DatasetStageConfig(stage, selection), fits)
    print(
        f"fit/bake/selection: {time.perf_counter() - start:.0f} s ({args.train} + {args.val} frames, "
        f"gap {args.gap}, {args.fits} fits)"
    )
    print(
        "| run | seconds | best epoch | predictor | val PSNR (dB) | val mm | held-out PSNR (dB) "
        "| held-out mm | novel PSNR (dB) | novel mm |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for base in args.bases.split(","):
        run = args.out / f"run_{base}_{args.train}_{args.fits}"
        model = stage_config(ModelConfig, "model", "cpu", base=base, resolution=args.model_res)
        config = stage_config(
            train.TrainConfig,
            "train",
            "cpu",
            epochs=args.epochs,
            device="cpu",
            progress=False,
            tensorboard=False,
        )
        start = time.perf_counter()
        resume = train.has_checkpoint(run)
        result = train.run(train.TrainStageConfig(bake, run, model, config, resume=resume))
        seconds = time.perf_counter() - start
        metrics = evaluate.run(
            stage_config(
                evaluate.EvaluateConfig,
                "evaluate",
                run=run,
                truth_frames=args.truth_frames,
                novel_poses=args.novel_poses,
                image_poses=args.image_poses,
            )
        )
        for name, val in metrics.metrics.items():
            cells = [f"{val['psnr_db']:.2f} | {val['displacement_mm']:.2f}"]
            for split in (metrics.truth, metrics.novel):
                m = split.get("metrics", {}).get(name, {})
                nan = float("nan")
                cells.append(f"{m.get('psnr_db', nan):.2f} | {m.get('displacement_mm', nan):.2f}")
            print(f"| {base} | {seconds:.0f} | {result.best_epoch + 1} | {name} | {' | '.join(cells)} |")


if __name__ == "__main__":
    main()
