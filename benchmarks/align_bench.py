"""Cost of the photometric pose alignment per frame (``avh bake --align pose``; issue 17's target: ≤ 1 s
per frame at 1024² on this machine), beyond the two bakes it composes.

    PYTHONPATH=src python benchmarks/align_bench.py --capture CAP --fits true --frames 0,3 --res 1024

Bakes the frames once (or reuses ``--out``), then times :func:`avh.bake.aligned.align_frames` (every
round; ``--workers N``: on N local worker processes, their start included, as in ``avh bake --align
pose``, where the first bake's workers are already started) ``--repeat`` times and prints
the median seconds per frame and per frame and round (this machine's timings vary by ±20% run to run).
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from avh.bake.align import AlignConfig
from avh.bake.aligned import align_frames
from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig, open_bake
from avh.bake.stage import run as bake
from avh.parallel import ExecutorConfig, session


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--capture", type=Path, required=True)
    parser.add_argument("--fits", default="true")
    parser.add_argument("--frames", default="0")
    parser.add_argument("--res", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=AlignConfig.rounds)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="align_bench."))
    frames = [int(f) for f in args.frames.split(",")]
    config = BakeStageConfig(
        args.capture, out / "bake", frames=frames, fits=args.fits, bake=BakeConfig(resolution=args.res)
    )
    result = bake(config)
    good = [f for f in frames if f not in result.failed]
    times = []
    executor = ExecutorConfig(workers=args.workers)
    with open_bake(config) as baker:
        for k in range(args.repeat):
            start = time.perf_counter()
            with session(executor):  # the workers start once for every round
                align_frames(baker, good, AlignConfig(rounds=args.rounds), out / f"aligned_fits{k}", executor)
            times.append(time.perf_counter() - start)
    per_frame = statistics.median(times) / max(len(good), 1)
    print(f"runs (s): {', '.join(f'{t:.2f}' for t in times)}")
    print("| res | frames | rounds | workers | s per frame | s per frame and round |")
    print("|---|---|---|---|---|---|")
    print(
        f"| {args.res} | {len(good)} | {args.rounds} | {args.workers} | {per_frame:.2f} "
        f"| {per_frame / max(args.rounds, 1):.2f} |"
    )


if __name__ == "__main__":
    main()
