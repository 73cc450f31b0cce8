"""The ``avh`` command line: one subcommand per pipeline stage, plus ``demo``.

Thin by design: parse arguments, build the stage's config, call the stage. Errors of type
:class:`avh.errors.AvhError` are printed as one line, without a traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import click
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


def main() -> None:
    """Entry point: run the app, turning :class:`AvhError` into one line on stderr and exit code 2."""
    try:
        app(standalone_mode=False)
    except AvhError as exc:
        typer.echo(f"avh: error: {exc}", err=True)
        sys.exit(2)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except (click.Abort, KeyboardInterrupt):
        typer.echo("avh: aborted", err=True)
        sys.exit(130)
