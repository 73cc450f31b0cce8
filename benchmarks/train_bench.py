"""Network speed: training steps/s (Adam, the paper's loss) and inference fps at batch 1, per variant.

Variants: fp32 eager; bf16 autocast + channels-last; the same under torch.compile; and, for inference,
torch.compile with CUDA graphs ("reduce-overhead"). Off CUDA only fp32 eager runs (the others are CUDA
options of the training code). Writes OUT/results.md and OUT/results.json.

    PYTHONPATH=src python benchmarks/train_bench.py --device cuda                # paper config, 1024²
    PYTHONPATH=src python benchmarks/train_bench.py --device cpu --fc 4 --latent 16 --resolution 16
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from avh.model.losses import avh_loss
from avh.model.network import AVHNet, count_parameters
from avh.model.speed import inference_fps, timed


@dataclass
class Variant:
    name: str
    autocast: bool
    channels_last: bool
    compile_mode: str | None  # None: eager
    inference_only: bool = False


VARIANTS = [
    Variant("fp32 eager", False, False, None),
    Variant("bf16 + channels-last", True, True, None),
    Variant("bf16 + channels-last + compile", True, True, "default"),
    Variant(
        "bf16 + channels-last + compile + CUDA graphs", True, True, "reduce-overhead", inference_only=True
    ),
]


def synthetic_batch(
    batch: int, n_joints: int, resolution: int, device: torch.device
) -> dict[str, torch.Tensor]:
    g = torch.Generator(device="cpu").manual_seed(0)
    maps = {
        "pose": torch.randn(batch, n_joints, 3, generator=g),
        "texture": torch.rand(batch, 3, resolution, resolution, generator=g),
        "displacement": (torch.rand(batch, 3, resolution, resolution, generator=g) - 0.5) * 0.08,
        "confidence": torch.rand(batch, 1, resolution, resolution, generator=g),
        "visibility": torch.rand(batch, 1, resolution, resolution, generator=g),
        "valid": torch.rand(batch, 1, resolution, resolution, generator=g) > 0.3,
    }
    return {k: v.to(device) for k, v in maps.items()}


def build(args: argparse.Namespace, variant: Variant, device: torch.device) -> tuple[AVHNet, torch.nn.Module]:
    torch.manual_seed(0)
    model = AVHNet(args.joints, args.fc, args.latent, args.resolution, args.hidden).to(device)
    if variant.channels_last:
        model = model.to(memory_format=torch.channels_last)
    runnable = torch.compile(model, mode=variant.compile_mode) if variant.compile_mode else model
    return model, runnable


def train_steps_per_second(args: argparse.Namespace, variant: Variant, device: torch.device) -> float:
    model, runnable = build(args, variant, device)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.00131)
    batch = synthetic_batch(args.batch, args.joints, args.resolution, device)
    model.train()

    def step() -> None:
        with torch.autocast(device.type, torch.bfloat16, enabled=variant.autocast):
            texture, displacement = runnable(batch["pose"])
        loss = avh_loss(texture, displacement, batch)["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return 1 / timed(step, device, warmup=args.warmup, min_seconds=args.seconds)


def measure(args: argparse.Namespace, variant: Variant, device: torch.device) -> dict[str, float | str]:
    row: dict[str, float | str] = {"variant": variant.name}
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    start = time.perf_counter()
    if not variant.inference_only:
        steps = train_steps_per_second(args, variant, device)
        row["train_steps_per_s"] = steps
        row["train_frames_per_s"] = steps * args.batch
        row["paper_run_min"] = args.epochs * math.ceil(args.frames / args.batch) / steps / 60
        if device.type == "cuda":
            row["train_peak_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
    _, runnable = build(args, variant, device)
    row["inference_fps"] = inference_fps(
        runnable,
        args.joints,
        device,
        batch=1,
        autocast=variant.autocast,
        warmup=args.warmup,
        min_seconds=args.seconds,
    )
    row["seconds"] = time.perf_counter() - start
    return row


def markdown(rows: list[dict], header: str, args: argparse.Namespace) -> str:
    lines = [
        header,
        "",
        f"| variant | train steps/s (batch {args.batch}) | frames/s "
        f"| {args.epochs} epochs × {args.frames} frames "
        "(min) | peak GiB | inference fps (batch 1) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:

        def cell(key: str, fmt: str, row: dict = r) -> str:
            return format(row[key], fmt) if key in row else "–"

        lines.append(
            f"| {r['variant']} | {cell('train_steps_per_s', '.2f')} | {cell('train_frames_per_s', '.1f')} "
            f"| {cell('paper_run_min', '.1f')} | {cell('train_peak_gib', '.1f')} "
            f"| {cell('inference_fps', '.1f')} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--fc", type=int, default=32)
    parser.add_argument("--latent", type=int, default=1024)
    parser.add_argument("--resolution", type=int, default=1024)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--joints", type=int, default=23)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=500, help="for the run-time estimate")
    parser.add_argument("--frames", type=int, default=100, help="training frames, for the run-time estimate")
    parser.add_argument("--seconds", type=float, default=5.0, help="minimum timed seconds per measurement")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument(
        "--variants", default="all", help="comma-separated indices into the variant list, or all"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/train_bench"))
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
        torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False  # fp32 means fp32
    chosen = VARIANTS if args.variants == "all" else [VARIANTS[int(i)] for i in args.variants.split(",")]
    if device.type != "cuda":
        chosen = [v for v in chosen if not (v.autocast or v.channels_last or v.compile_mode)]
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
    else:
        name = f"CPU ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"
    with torch.device("meta"):
        params = count_parameters(AVHNet(args.joints, args.fc, args.latent, args.resolution, args.hidden))
    header = (
        f"{name}, torch {torch.__version__}: fc {args.fc}, latent {args.latent}, {args.resolution}², "
        f"hidden {args.hidden}, {params / 1e6:.3f} M parameters"
    )
    rows = []
    for variant in chosen:
        try:
            rows.append(measure(args, variant, device))
        except Exception as exc:  # one failing variant (e.g. a compile error) must not lose the others
            rows.append({"variant": variant.name, "error": f"{type(exc).__name__}: {exc}"[:300]})
        print(json.dumps(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(
        json.dumps(
            {"device": name, "config": vars(args) | {"out": str(args.out)}, "params": params, "rows": rows},
            indent=2,
        )
        + "\n"
    )
    table = markdown([r for r in rows if "error" not in r], header, args)
    errors = "".join(f"\n- {r['variant']}: {r['error']}" for r in rows if "error" in r)
    (args.out / "results.md").write_text(table + errors + "\n")
    print(table + errors)


if __name__ == "__main__":
    main()
