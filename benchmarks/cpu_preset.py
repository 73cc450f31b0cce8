"""The ``cpu`` preset end to end on a stand-in for the demo dataset: write smooth synthetic maps (the bake
preset's resolution and the select preset's frame counts, 23 joints) as a dataset folder, train with the
preset, evaluate against the baselines. Prints the training time and the metrics table.

    PYTHONPATH=src python benchmarks/cpu_preset.py [--out benchmarks/out/cpu_preset] [--epochs N]
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from avh.config import PRESETS, stage_config
from avh.model.data import smooth_splits, write_dataset
from avh.model.evaluate import evaluate_run, markdown_table
from avh.model.network import ModelConfig
from avh.model.train import TrainConfig, train_folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/cpu_preset"))
    parser.add_argument("--epochs", type=int, default=None, help="override the preset's epochs")
    args = parser.parse_args()
    preset = PRESETS["cpu"]
    shutil.rmtree(args.out, ignore_errors=True)
    start = time.perf_counter()
    splits = smooth_splits(preset["select"]["train"], preset["select"]["val"], preset["bake"]["resolution"])
    write_dataset(args.out / "dataset", splits)
    print(f"dataset: {len(splits.train)} + {len(splits.val)} frames at {splits.train.resolution}², "
          f"{time.perf_counter() - start:.1f} s")
    model_config = stage_config(ModelConfig, "model", "cpu")
    config = stage_config(TrainConfig, "train", "cpu", epochs=args.epochs, device="cpu", progress=False)
    start = time.perf_counter()
    result = train_folder(args.out / "dataset", args.out / "run", model_config, config)
    wall = time.perf_counter() - start
    print(f"train: {result.epochs} epochs, {wall:.1f} s wall ({result.seconds:.1f} s in epochs), "
          f"final val loss {result.final_val_loss:.4e}, best {result.best_val_loss:.4e}")
    print(markdown_table(evaluate_run(args.out / "run")["metrics"]))


if __name__ == "__main__":
    main()
