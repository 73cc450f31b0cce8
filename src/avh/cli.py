"""The ``avh`` command line: one subcommand per pipeline stage, plus ``demo``.

Thin by design: the options come from the stage configs (:mod:`avh.cli_options`), a command builds the
configs and calls the stage's ``run``. A failure is one line on stderr (:mod:`avh.cli_errors`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from avh.avatar.animate import AnimateConfig
from avh.avatar.package import PackageConfig
from avh.bake.align import AlignConfig
from avh.bake.frame import BakeConfig
from avh.bake.register import RegisterConfig
from avh.bake.stage import BakeStageConfig
from avh.body.motion import MotionOptions
from avh.capture.ingest import ImportConfig
from avh.cli_errors import DEBUG_ENV, AvhGroup, route_output, set_debug
from avh.cli_options import Fields, config_options, path
from avh.dataset.select import SelectConfig
from avh.dataset.selection import SelectStageConfig
from avh.demo import DemoConfig
from avh.errors import AvhError
from avh.fit.refine import FitConfig
from avh.fit.stage import FitStageConfig
from avh.model.evaluate import EvaluateConfig
from avh.model.export import ExportConfig
from avh.model.network import ModelConfig
from avh.model.sweep import SweepConfig
from avh.model.train import TrainConfig, TrainStageConfig
from avh.parallel import ExecutorConfig
from avh.report.page import ReportConfig
from avh.synthetic.capture import SynthConfig

if TYPE_CHECKING:
    from avh.model.sides import Sides

app = typer.Typer(
    cls=AvhGroup,
    help="Animatable virtual humans: bake a volumetric capture into UV maps and learn pose → maps.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
body_app = typer.Typer(help="Body models: inspect their mesh, UV layout and joints.", no_args_is_help=True)
app.add_typer(body_app, name="body")
capture_app = typer.Typer(
    help="Capture folders: import your own, or make the synthetic performer.", no_args_is_help=True
)
app.add_typer(capture_app, name="capture")


@app.callback()
def _everywhere(
    debug: Annotated[
        bool, typer.Option("--debug", help=f"show the traceback of a failure (also: {DEBUG_ENV}=1)")
    ] = False,
) -> None:
    set_debug(debug)
    route_output()


MODEL = Fields(ModelConfig, "model", stage="model", skip=("n_joints",), into=("stage", "model"))
TRAIN = Fields(TrainConfig, "train", stage="train", into=("stage", "train"))


def executor(key: str) -> Fields:
    """The executor's options (local processes or a Dask cluster) of a per-frame stage's config ``key``."""
    return Fields(ExecutorConfig, "executor", into=(key, "executor"))


@body_app.command("info")
def body_info(
    model: Annotated[str, typer.Option(help="'anny' or 'smpl'")] = "anny",
    model_path: Annotated[
        Path | None, typer.Option(help="SMPL model file (.npz or .pkl)", parser=path)
    ] = None,
    uv_path: Annotated[Path | None, typer.Option(help="SMPL UV layout OBJ", parser=path)] = None,
) -> None:
    """Print a body model's mesh, UV layout and pose joints."""
    from avh.body import load_body

    kwargs = {} if model == "anny" else {"model_path": model_path, "uv_path": uv_path}
    body = load_body(model, **kwargs)
    typer.echo(
        f"{body.name}: {body.n_vertices} vertices, {len(body.faces)} triangles, "
        f"{len(body.uv)} UV coordinates, up axis {body.up_axis}, shape dim {body.shape_dim}"
    )
    for i, (joint, smpl) in enumerate(zip(body.joint_names, body.smpl_names, strict=True)):
        parent = body.joint_parents[i]
        parent_name = body.joint_names[parent] if parent >= 0 else "-"
        typer.echo(f"  {i:2d} {joint:<14} SMPL {smpl:<12} parent {parent_name}")


@app.command("train")
@config_options(
    Fields(TrainStageConfig, "stage", arguments=("dataset",), skip=("model", "train")),
    MODEL,
    TRAIN,
    preset=True,
)
def train_cmd(stage: TrainStageConfig, given: dict[str, dict[str, Any]]) -> None:
    """Train the pose -> (texture, displacement) network; under torchrun on every GPU (DDP).

    With --resume the run's own settings are used: the options given may change only those that do not
    change what an epoch computes (epochs, device, ...)."""
    import dataclasses

    from avh.model import train

    if stage.resume and (stage.out / "config.json").is_file():  # the run's settings, with those given
        model, config = train.run_configs(stage.out, **given["train"], **given["model"])
        stage = dataclasses.replace(stage, model=model, train=config)
    result = train.run(stage)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, one summary
        typer.echo(
            f"{stage.out}: {result.epochs} epochs, final validation loss {result.final_val_loss:.4e}, best "
            f"{result.best_val_loss:.4e} (epoch {result.best_epoch + 1}), {result.seconds / 60:.1f} min"
            + (f", with {result.mirrored} mirrored frames" if stage.train.mirror else "")
        )


@app.command("evaluate")
@config_options(
    Fields(EvaluateConfig, "config", arguments=("run",), skip=("motion_options", "executor")),
    Fields(MotionOptions, "motion_options", into=("config", "motion_options")),
    executor("config"),
)
def evaluate_cmd(config: EvaluateConfig) -> None:
    """Evaluate a run's best model and two baselines on validation frames (and, on a synthetic capture,
    against the truth of held-out frames and novel poses); writes RUN/metrics.json."""
    from avh.model import evaluate

    typer.echo(evaluate.report(evaluate.run(config)))


@app.command("sweep")
@config_options(
    Fields(SweepConfig, "stage", arguments=("dataset",), skip=("configs", "model", "train")),
    MODEL,
    TRAIN,
    preset=True,
)
def sweep_cmd(
    configs: Annotated[str, typer.Option(help="fc:latent pairs, e.g. 16:512,32:1024")], stage: SweepConfig
) -> None:
    """Train several network sizes and tabulate them like the paper's Table 1."""
    import dataclasses

    from avh.model import sweep

    sweep.run(dataclasses.replace(stage, configs=sweep.parse_configs(configs)))
    typer.echo((stage.out / "table.md").read_text().rstrip())


@app.command("export-onnx")
@config_options(Fields(ExportConfig, "config", arguments=("run",)))
def export_onnx_cmd(config: ExportConfig) -> None:
    """Export a run's best model as one ONNX file."""
    from avh.model import export

    typer.echo(f"wrote {export.run(config)}")


@app.command("export-avatar")
@config_options(
    Fields(PackageConfig, "config", arguments=("run",), skip=("motion_options",)),
    Fields(MotionOptions, "motion_options", into=("config", "motion_options")),
)
def export_avatar_cmd(config: PackageConfig) -> None:
    """Export a run as a real-time avatar package: the network (ONNX), the skinned body (GLB), how an
    engine drives them (JSON), and optionally a motion clip to play."""
    from avh.avatar import package

    result = package.run(config)
    clip = f", motion.json ({result.motion_frames} frames)" if result.motion_frames is not None else ""
    typer.echo(
        f"{result.out}: avatar.onnx, body.glb ({result.vertices} vertices, {result.joints} pose joints), "
        f"avatar.json{clip}"
    )


@app.command("view")
def view_cmd(
    package: Annotated[
        Path, typer.Argument(help="avatar package folder written by 'avh export-avatar'", parser=path)
    ],
    port: Annotated[
        int, typer.Option(help="local port to serve on (0: any free one)", min=0, max=65535)
    ] = 8765,
    browser: Annotated[bool, typer.Option(help="open the viewer in the default web browser")] = True,
) -> None:
    """Serve the browser viewer (three.js + onnxruntime-web) and a package locally; Ctrl-C stops."""
    import webbrowser

    from avh.viewer import make_server, viewer_url

    server = make_server(package, port)
    url = viewer_url(server)
    typer.echo(f"avh view: {package} at {url} (Ctrl-C to stop)")
    if browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


@app.command("report")
@config_options(Fields(ReportConfig, "config", arguments=("run",)))
def report_cmd(config: ReportConfig) -> None:
    """Write one self-contained HTML page of what the run's stages did and how well, with figures."""
    from avh.report import page

    typer.echo(f"wrote {page.run(config)}")


@app.command("animate")
@config_options(
    Fields(AnimateConfig, "config", arguments=("run",), skip=("motion_options", "executor")),
    Fields(MotionOptions, "motion_options", into=("config", "motion_options")),
    executor("config"),
)
def animate_cmd(config: AnimateConfig) -> None:
    """Synthesize the maps of new poses (fits, or an SMPL motion retargeted to the run's body) and write
    each as a textured, displaced mesh."""
    from avh.avatar import animate

    result = animate.run(config)
    typer.echo(
        f"{config.out}: {len(result.poses)} avatars ({result.vertices} vertices, {result.subdivision_levels} "
        f"subdivisions, {result.resolution}² maps) in {result.seconds:.1f} s"
    )
    if text := animate.beyond_text(result.beyond_reach, len(result.poses)):
        typer.echo(text)


@capture_app.command("import")
@config_options(Fields(ImportConfig, "config", arguments=("scans",)))
def capture_import(config: ImportConfig) -> None:
    """Make a capture folder from your scans and SMPL fits: frames matched by the number in their names,
    scans rewritten in metres and the body model's axes (textured OBJ, or PLY with vertex colours), fits
    converted (retargeted onto anny)."""
    from avh.capture import ingest

    result = ingest.run(config)
    skipped = len(result.scans_without_fit) + len(result.fits_without_scan)
    typer.echo(
        f"{config.out}: {len(result.frames)} frames ({result.converted} scans converted, {skipped} "
        f"frames without a scan or a fit skipped, see import.json)"
    )


@capture_app.command("synth")
@config_options(
    Fields(SynthConfig, "config", stage="capture", skip=("motion_options", "executor")),
    Fields(MotionOptions, "motion_options", into=("config", "motion_options")),
    executor("config"),
)
def capture_synth(config: SynthConfig) -> None:
    """Write the synthetic performer: scans, fits and ground truth in the capture folder layout."""
    from avh.synthetic import capture

    result = capture.run(config)
    typer.echo(f"wrote {config.out} in {result.timings['total']:.1f} s")


def _frame_list(frames: str) -> list[int] | None:
    """``--frames``: None for 'all', else the list of frame indices (each once, in the order given)."""
    if frames == "all":
        return None
    try:
        chosen = [int(f) for f in frames.split(",") if f.strip()]
    except ValueError:
        chosen = []
    if not chosen:
        raise AvhError(f"--frames must be 'all', 'selected' or a list like 0,5,9; got {frames!r}")
    return list(dict.fromkeys(chosen))


FramesOption = Annotated[str, typer.Option(help="'all' or a list like 0,5,9")]


@app.command("fit")
@config_options(
    Fields(FitStageConfig, "stage", arguments=("capture",), skip=("frames", "fit", "executor")),
    Fields(FitConfig, "fit", stage="fit", into=("stage", "fit")),
    executor("stage"),
    preset=True,
)
def fit_cmd(stage: FitStageConfig, frames: FramesOption = "all") -> None:
    """Refine the capture's body fits to its scans, with one shape shared by the sequence (which draws on
    the whole capture, whatever --frames)."""
    import dataclasses

    from avh.fit import stage as fit

    if frames == "selected":
        raise AvhError("--frames must be 'all' or a list like 0,5,9 for avh fit")
    result = fit.run(dataclasses.replace(stage, frames=_frame_list(frames)))
    typer.echo(
        f"{stage.out}: {len(result.frames)} frames, {len(result.refined)} refined, "
        f"{len(result.kept_provided)} kept the provided fit, {result.mean_seconds:.1f} s per frame"
    )
    t = result.truth
    if "vertex_error_mean_mm_before" in t:
        typer.echo(
            f"against the ground truth: mean vertex error {t['vertex_error_mean_mm_before']:.2f} "
            f"-> {t['vertex_error_mean_mm_after']:.2f} mm, joint angle error "
            f"{t['joint_angle_error_deg_before']:.3f} -> {t['joint_angle_error_deg_after']:.3f}°"
        )
    if "shared_joint_error_deg_before" in t:
        typer.echo(
            f"joint error every frame shares {t['shared_joint_error_deg_before']:.3f} -> "
            f"{t['shared_joint_error_deg_after']:.3f}°, the rest per frame "
            f"{t['per_frame_joint_error_deg_before']:.3f} -> {t['per_frame_joint_error_deg_after']:.3f}°"
        )


@app.command("bake")
@config_options(
    Fields(
        BakeStageConfig, "stage", arguments=("capture",), skip=("frames", "bake", "alignment", "executor")
    ),
    executor("stage"),
    Fields(
        BakeConfig,
        "bake",
        stage="bake",
        skip=("registration",),
        into=("stage", "bake"),
        aliases={"resolution": "--res"},
    ),
    Fields(RegisterConfig, "registration", prefix="registration-", into=("bake", "registration")),
    Fields(AlignConfig, "alignment", prefix="align-", into=("stage", "alignment")),
    Fields(SelectConfig, "select", stage="select"),
    preset=True,
)
def bake_cmd(
    stage: BakeStageConfig,
    select: SelectConfig,
    preset: str | None,
    frames: Annotated[
        str, typer.Option(help="'all', 'selected' (pose selection, baking on demand) or a list like 0,5,9")
    ] = "all",
    refine: Annotated[
        bool, typer.Option(help="with --fits FOLDER: refine the frames it bakes into FOLDER first (avh fit)")
    ] = False,
) -> None:
    """Bake each frame's scan into the body's UV space: texture, displacement, confidence, visibility.
    The selection's options count with --frames selected."""
    import dataclasses

    from avh.bake import stage as bake
    from avh.config import stage_config
    from avh.dataset import build
    from avh.fit.stage import RefinedFits
    from avh.model.sides import dataset_sides

    fits = None
    if refine:
        if stage.fits in ("provided", "true"):
            raise AvhError("--refine needs a folder for the fits it refines: --fits FOLDER")
        fits = RefinedFits(stage.capture, Path(stage.fits), stage_config(FitConfig, "fit", preset))
    if frames == "selected":
        result = build.run(build.DatasetStageConfig(stage, select), fits).bake
    else:
        result = bake.run(dataclasses.replace(stage, frames=_frame_list(frames)), fits)
    typer.echo(
        f"{stage.out}: {len(result.frames)} frames, {len(result.failed)} failed, "
        f"mean confidence {result.mean_confidence or 0:.3f}"
        + (
            f", the frames' textures agree to {result.frame_agreement_db:.2f} dB"
            if result.frame_agreement_db is not None
            else ""
        )
    )
    if result.truth:
        typer.echo("against the ground truth: " + ", ".join(f"{k} {v:.3f}" for k, v in result.truth.items()))
    if kept := result.truth_kept:
        typer.echo(
            f"over the frames the quality filter keeps: coverage {kept['coverage']:.1%}, texture PSNR "
            f"{kept['psnr_confident_db']:.2f} dB, surface error {kept['surface_error_mean_mm']:.2f} mm"
        )
    if frames == "selected":
        _echo_sides(lambda: dataset_sides(stage.out))


def _echo_sides(find: Callable[[], Sides | None]) -> None:
    """The training poses' one-sided and still joints that ``find`` finds (:mod:`avh.model.sides`),
    if any."""
    from avh.model.sides import sides_lines

    if lines := sides_lines(find):
        typer.echo(
            "the training poses show these bends on one side only, or never: a new pose that makes them "
            "lies beyond their reach (capture them too; --mirror stands in for the other side's in part)"
        )
        for line in lines:
            typer.echo(f"  {line}")


@app.command("select")
@config_options(
    Fields(SelectStageConfig, "stage", arguments=("capture",), skip=("select",)),
    Fields(SelectConfig, "select", stage="select", into=("stage", "select")),
    preset=True,
)
def select_cmd(stage: SelectStageConfig) -> None:
    """Pick varied training poses by k-means on the fits (no quality filter: see bake --frames selected)."""
    from avh.dataset import selection
    from avh.model.sides import capture_sides

    result = selection.run(stage)
    chosen = result.selection
    typer.echo(f"{stage.out}: {len(chosen.train)} training and {len(chosen.val)} validation frames")
    _echo_sides(lambda: capture_sides(stage.capture, chosen.train))
    if stage.figures is not None:
        typer.echo(
            f"{stage.figures}: mean distance to the nearest selected pose "
            f"{result.figures['selection_mean']:.3f} (uniform in time {result.figures['uniform_mean']:.3f})"
        )


@app.command("demo")
@config_options(Fields(DemoConfig, "config"))
def demo_cmd(config: DemoConfig) -> None:
    """Run the whole pipeline on the embedded synthetic performer: capture, bake, select, train, export,
    animate held-out poses."""
    from avh import demo

    result = demo.run(config)
    scores = ", ".join(
        f"{name} {m['psnr_db']:.2f} dB / {m['displacement_mm']:.2f} mm"
        for name, m in result.evaluation_novel.items()
    )
    typer.echo(
        f"{config.out}: done in {sum(result.seconds.values()) / 60:.1f} min; novel poses against the "
        f"truth: {scores}; engine package in {config.out / 'avatar'}; "
        f"avatars in {config.out / 'animation'}; report {result.report}"
    )


def main() -> None:
    """Entry point: every failure is one line on stderr (:mod:`avh.cli_errors`)."""
    app()
