"""Time pose selection over a long capture: python benchmarks/select_bench.py [--frames 10000]."""

import argparse
import time

import numpy as np

from avh.dataset.select import SelectConfig, select_frames


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--train", type=int, default=100)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    t = np.arange(args.frames)[:, None, None] / 25.0
    poses = np.sin(rng.uniform(0.1, 1.0, (1, 23, 3)) * t + rng.uniform(0, 6.3, (1, 23, 3)))
    poses = (poses + rng.normal(scale=0.02, size=poses.shape)).astype(np.float32)
    start = time.perf_counter()
    sel = select_frames(poses, range(args.frames), SelectConfig(train=args.train, val=10))
    elapsed = time.perf_counter() - start
    print(f"selected {len(sel.train)} train + {len(sel.val)} val of {args.frames} frames in {elapsed:.2f} s")


if __name__ == "__main__":
    main()
