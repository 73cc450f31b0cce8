"""The bake of a synthetic take on Dask LocalClusters of 1 and 2 single-threaded workers (issue 14):
wall time, speed-up as a ratio (both in one run, on the same machine state), peak memory per worker.

    PYTHONPATH=src python benchmarks/cluster_bench.py --frames 2000 --res 512      # the issue's take
    PYTHONPATH=src python benchmarks/cluster_bench.py --frames 60 --res 512        # what fits a shared box
    PYTHONPATH=src python benchmarks/cluster_bench.py --capture CAP --frames 60    # a capture made before

Makes the take with ``avh capture synth``'s defaults (inline; ``--capture`` reuses one and bakes its first
``--frames`` frames), then bakes it with ``--cluster local:N`` for each N of ``--workers`` (default 1,2),
each into its own folder, so every run bakes every frame. Wall time includes starting the cluster and
each worker's one-time setup (body model, texel map), as a user sees it. Peak memory: the largest RSS
each worker process reached (sampled every 0.2 s). Prints a Markdown table and the per-frame cost that
a take on N machines scales from. Needs the ``cluster`` extra (Dask distributed; psutil, which samples
the memory, comes with it).
"""

import argparse
import tempfile
import threading
import time
from pathlib import Path

import psutil

from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig
from avh.bake.stage import run as bake
from avh.capture.layout import read_capture
from avh.parallel import ExecutorConfig
from avh.synthetic.capture import SynthConfig
from avh.synthetic.capture import run as synthesize


class PeakMemory:
    """The peak RSS of each child process of this one (the cluster's workers), sampled in a thread."""

    def __init__(self) -> None:
        self.peaks: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.wait(0.2):
            for child in psutil.Process().children(recursive=True):
                try:
                    rss = child.memory_info().rss
                except psutil.Error:
                    continue
                self.peaks[child.pid] = max(self.peaks.get(child.pid, 0), rss)

    def __enter__(self) -> "PeakMemory":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def workers(self, n: int) -> list[float]:
        """The ``n`` largest peaks (GB): the workers (a worker that died and was started again counts
        once per process)."""
        return sorted((rss / 1e9 for rss in self.peaks.values()), reverse=True)[:n]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--res", type=int, default=512)
    parser.add_argument("--workers", default="1,2", help="cluster sizes to bake with, e.g. 1,2")
    parser.add_argument("--capture", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="cluster_bench."))
    capture = args.capture or out / "capture"
    if args.capture is None:
        start = time.perf_counter()
        synthesize(SynthConfig(out=capture, frames=args.frames, contact_sheet=False))
        print(f"capture {capture}: {args.frames} frames in {time.perf_counter() - start:.0f} s")
    frames = read_capture(capture).frames[: args.frames]
    sizes = [int(n) for n in args.workers.split(",")]
    print(f"baking {len(frames)} frames at {args.res}² with --cluster local:N, N in {sizes}\n")
    rows, walls = [], {}
    for n in sizes:
        config = BakeStageConfig(
            capture,
            out / f"bake_local{n}",
            frames,
            bake=BakeConfig(resolution=args.res),
            executor=ExecutorConfig(cluster=f"local:{n}"),
        )
        with PeakMemory() as memory:
            start = time.perf_counter()
            result = bake(config)
            walls[n] = time.perf_counter() - start
        peaks = memory.workers(n)
        per_frame = result.mean_seconds or 0.0
        rows.append(
            f"| local:{n} | {walls[n]:.1f} | {walls[n] / len(frames):.2f} | "
            f"{walls[sizes[0]] / walls[n]:.2f}× | {per_frame:.2f} | {max(peaks):.2f} | {len(result.failed)} |"
        )
    header = ["cluster", "wall (s)", "wall per frame (s)", f"speed-up over local:{sizes[0]}"]
    header += ["bake per frame (s)", "peak RSS per worker (GB)", "failed frames"]
    print("| " + " | ".join(header) + " |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
