"""The ``avh`` command line: one subcommand per pipeline stage, plus ``demo``.

Thin by design: parse arguments, build the stage's config, call the stage. Errors of type
:class:`avh.errors.AvhError` are printed as one line, without a traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from avh.errors import AvhError

app = typer.Typer(
    help="Animatable virtual humans: bake a volumetric capture into UV maps, learn pose → maps, animate.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
body_app = typer.Typer(help="Body models: inspect, pose, export.", no_args_is_help=True)
app.add_typer(body_app, name="body")
capture_app = typer.Typer(help="Capture folders: the synthetic performer.", no_args_is_help=True)
app.add_typer(capture_app, name="capture")


@body_app.command("info")
def body_info(
    model: Annotated[str, typer.Option(help="'anny' or 'smpl'")] = "anny",
    model_path: Annotated[Path | None, typer.Option(help="SMPL model file (.npz or .pkl)")] = None,
    uv_path: Annotated[Path | None, typer.Option(help="SMPL UV layout OBJ")] = None,
) -> None:
    """Print a body model's mesh, UV layout and pose joints."""
    from avh.body import load_body

    kwargs = {} if model == "anny" else {"model_path": model_path, "uv_path": uv_path}
    body = load_body(model, **kwargs)
    typer.echo(f"{body.name}: {body.n_vertices} vertices, {len(body.faces)} triangles, "
               f"{len(body.uv)} UV coordinates, up axis {body.up_axis}, shape dim {body.shape_dim}")
    for i, (joint, smpl) in enumerate(zip(body.joint_names, body.smpl_names, strict=True)):
        parent = body.joint_parents[i]
        parent_name = body.joint_names[parent] if parent >= 0 else "-"
        typer.echo(f"  {i:2d} {joint:<14} SMPL {smpl:<12} parent {parent_name}")


@capture_app.command("synth")
def capture_synth(
    out: Annotated[Path, typer.Option(help="capture folder to write; a rerun resumes it")],
    frames: Annotated[int, typer.Option(help="number of frames (25 fps)")] = 250,
    seed: Annotated[int, typer.Option(help="seed of everything random")] = 0,
    motion: Annotated[Path | None, typer.Option(help="SMPL motion (AMASS .npz, EasyMocap) to use")] = None,
    gt_res: Annotated[int, typer.Option(help="resolution of the ground-truth maps")] = 512,
    atlas_res: Annotated[int, typer.Option(help="resolution of each scan's texture atlas")] = 2048,
    triangles: Annotated[int, typer.Option(help="triangles per scan mesh")] = 60_000,
    segment_length: Annotated[int, typer.Option(help="frames per topology/atlas segment")] = 25,
    subdivision: Annotated[int, typer.Option(help="subdivisions of the body mesh for the true surface")] = 1,
    broken_every: Annotated[int, typer.Option(help="about one broken frame per this many frames")] = 60,
    contact_sheet: Annotated[bool, typer.Option(help="render contact_sheet.png")] = True,
) -> None:
    """Write the synthetic performer: scans, fits and ground truth in the capture folder layout."""
    from avh.capture.synthetic import SynthConfig, synthesize_capture

    config = SynthConfig(out=out, frames=frames, seed=seed, motion=motion, gt_res=gt_res, atlas_res=atlas_res,
                         triangles=triangles, segment_length=segment_length, subdivision=subdivision,
                         broken_every=broken_every, contact_sheet=contact_sheet)  # fmt: skip
    timings = synthesize_capture(config)
    typer.echo(f"wrote {out} in {timings['total']:.1f} s")


def main() -> None:
    """Entry point: Typer handles usage errors; an :class:`AvhError` becomes one line and exit code 2."""
    try:
        app()
    except AvhError as exc:
        typer.echo(f"avh: error: {exc}", err=True)
        sys.exit(2)
