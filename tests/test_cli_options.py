"""CLI options made from the config dataclasses: names, help from the field docstrings, defaults and
presets, nested configs, and every real command offering its configs' fields."""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from avh.cli import app
from avh.cli_options import Fields, config_options, field_docs
from avh.config import PRESETS


@dataclass
class Inner:
    """A nested setting."""

    depth: int = 3
    """How deep it goes."""


@dataclass
class Outer:
    """A toy stage config."""

    source: Path
    """Where the input is."""
    rate: float = 25.0
    """Frames per second."""
    loud: bool = False
    """Say more."""
    name: str | None = None
    """A name, if any."""
    inner: Inner = field(default_factory=Inner)


def _toy_app(seen: dict) -> typer.Typer:
    toy = typer.Typer()

    @toy.command()
    @config_options(
        Fields(Outer, "outer", stage="toy", arguments=("source",), skip=("inner",)),
        Fields(Inner, "inner", prefix="inner-", into=("outer", "inner")),
        preset=True,
    )
    def command(outer: Outer, extra: int = 1, given: dict | None = None) -> None:
        seen.update(outer=outer, extra=extra, given=given)

    return toy


def test_fields_become_options_with_their_docstrings_and_defaults(monkeypatch):
    monkeypatch.setitem(PRESETS, "fast", {"toy": {"rate": 50.0}})
    seen: dict = {}
    toy = _toy_app(seen)
    helps = {p.name: p.help for p in typer.main.get_command(toy).params}
    assert helps["source"] == "Where the input is."
    assert helps["rate"] == "Frames per second. (default: 25.0; fast preset: 50.0)"
    assert helps["loud"] == "Say more. (default: False)" and helps["name"] == "A name, if any."
    assert helps["inner_depth"] == "How deep it goes. (default: 3)" and helps["extra"] is None
    result = CliRunner().invoke(toy, ["in.obj"], catch_exceptions=False)
    assert result.exit_code == 0
    assert seen["outer"] == Outer(Path("in.obj")) and seen["extra"] == 1
    assert seen["given"] == {"outer": {"source": Path("in.obj")}, "inner": {}}


def test_the_preset_then_the_command_line_override_the_defaults(monkeypatch):
    monkeypatch.setitem(PRESETS, "fast", {"toy": {"rate": 50.0, "loud": True}})
    seen: dict = {}
    args = ["x", "--preset", "fast", "--no-loud", "--inner-depth", "7", "--name", "n", "--extra", "4"]
    assert CliRunner().invoke(_toy_app(seen), args, catch_exceptions=False).exit_code == 0
    assert seen["outer"] == Outer(Path("x"), rate=50.0, loud=False, name="n", inner=Inner(7))
    assert seen["extra"] == 4


def test_field_docs_are_read_from_the_class_body():
    assert field_docs(Outer) == {
        "source": "Where the input is.",
        "rate": "Frames per second.",
        "loud": "Say more.",
        "name": "A name, if any.",
    }


def test_a_field_an_option_cannot_take_must_be_skipped():
    @dataclass
    class Listy:
        frames: list[int] = field(default_factory=list)

    with pytest.raises(TypeError, match="Listy.frames"):
        config_options(Fields(Listy, "listy"))(lambda listy: None)


def _params(command: str) -> set[str]:
    return {p.name for p in _command(command).params if p.name}


def _command(path: str, root: typer.Typer = app):
    command = typer.main.get_command(root)
    for part in path.split():
        command = command.commands[part]  # a group's subcommand
    return command


@pytest.mark.parametrize(
    "command, configs",
    [
        ("capture synth", ["SynthConfig", "MotionOptions", "ExecutorConfig"]),
        ("capture import", ["ImportConfig"]),
        ("fit", ["FitStageConfig", "FitConfig", "ExecutorConfig"]),
        ("bake", ["BakeStageConfig", "BakeConfig", "SelectConfig", "AlignConfig", "ExecutorConfig"]),
        ("select", ["SelectStageConfig", "SelectConfig"]),
        ("train", ["TrainStageConfig", "ModelConfig", "TrainConfig"]),
        ("evaluate", ["EvaluateConfig", "ExecutorConfig"]),
        ("animate", ["AnimateConfig", "MotionOptions", "ExecutorConfig"]),
        ("export-avatar", ["PackageConfig", "MotionOptions"]),
        ("export-onnx", ["ExportConfig"]),
        ("report", ["ReportConfig"]),
        ("demo", ["DemoConfig"]),
    ],
)
def test_every_setting_of_a_stage_is_an_option(command, configs):
    import avh.cli as cli

    offered = _params(command)
    for name in configs:
        cls = getattr(cli, name)
        for f in dataclasses.fields(cls):
            if (
                dataclasses.is_dataclass(f.type)
                or f.name in ("frames", "n_joints", "registration")
                or (
                    f.name
                    in ("select", "fit", "bake", "model", "train", "motion_options", "alignment", "executor")
                )
            ):
                continue  # nested configs are groups of their own; frame lists are the command's
            option = {"AlignConfig": "align_"}.get(name, "") + f.name  # a prefixed group
            assert option in offered, f"{command}: {name}.{f.name} is not an option"
