"""What each source of the bake's surface error costs on a synthetic capture (issue 17): the bake with
the true fits (sampling), without registration (what the registration removes), with the true shape and
the refined poses (the fit's pose), with the refined shape and the true poses (the fit's shape), and with
both refined (today's realistic path); a fits folder mixes them.

    PYTHONPATH=src python benchmarks/error_sources.py --capture CAP --fits REFINED --frames 0,3,6,9 --res 512

``REFINED`` is a folder of refined fits of those frames (``avh fit``'s output, or ``avh bake --refine``'s).
Prints a Markdown table of the ground-truth figures, means over the frames.
"""

import argparse
import shutil
import tempfile
from pathlib import Path

from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig
from avh.bake.stage import run as bake
from avh.capture.layout import frame_name

COLUMNS = ("surface_error_mean_mm", "surface_error_normal_mm", "surface_error_tangential_mm")


def mixed(folder: Path, shape_from: Path, poses_from: Path, frames: list[int]) -> Path:
    """A fits folder with the shape of ``shape_from`` and the frames' fits of ``poses_from``."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(shape_from / "shape.json", folder / "shape.json")
    for f in frames:
        shutil.copyfile(poses_from / f"{frame_name(f)}.json", folder / f"{frame_name(f)}.json")
    return folder


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--capture", type=Path, required=True)
    parser.add_argument("--fits", type=Path, required=True, help="the refined fits folder")
    parser.add_argument("--frames", type=str, default="0")
    parser.add_argument("--res", type=int, default=512)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="error_sources."))
    frames = [int(f) for f in args.frames.split(",")]
    true = args.capture / "ground_truth" / "fits"
    cases = {
        "true fits (sampling)": ("true", True),
        "true fits, no registration": ("true", False),
        "true shape, refined poses": (str(mixed(out / "fits_pose", true, args.fits, frames)), True),
        "refined shape, true poses": (str(mixed(out / "fits_shape", args.fits, true, frames)), True),
        "refined fits (today)": (str(args.fits), True),
    }
    print(f"capture {args.capture}: frames {frames} at {args.res}²\n")
    print("| fits | PSNR κ ≥ 0.5 | coverage | surface mean | normal | tangential | common tangential |")
    print("|---|---|---|---|---|---|---|")
    for k, (name, (fits, register)) in enumerate(cases.items()):
        config = BakeStageConfig(
            args.capture,
            out / f"bake{k}",
            frames=frames,
            fits=fits,
            bake=BakeConfig(resolution=args.res, register=register),
        )
        t = bake(config).truth
        common = t.get("common_tangential_mm", float("nan"))
        print(
            f"| {name} | {t['psnr_confident_db']:.2f} | {t['coverage']:.1%} "
            f"| {t['surface_error_mean_mm']:.2f} | "
            f"{t['surface_error_normal_mm']:.2f} | {t['surface_error_tangential_mm']:.2f} | {common:.2f} |"
        )


if __name__ == "__main__":
    main()
