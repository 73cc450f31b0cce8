import json

from typer.testing import CliRunner

from avh.cli import app
from avh.errors import AvhError
from avh.model import sides
from avh.model.sides import capture_sides


def test_avh_select_writes_the_selection_its_figures_and_the_training_poses_sides(tiny_capture, tmp_path):
    capture, _ = tiny_capture
    args = [
        "select",
        str(capture),
        "--out",
        str(tmp_path / "sel.json"),
        "--train",
        "3",
        "--val",
        "1",
        "--gap",
        "0",
        "--figures",
        str(tmp_path / "fig"),
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    selection = json.loads((tmp_path / "sel.json").read_text())
    assert len(selection["train"]) == 3 and len(selection["val"]) == 1
    assert not set(selection["train"]) & set(selection["val"])
    assert (tmp_path / "fig" / "selected_poses.png").stat().st_size > 1000
    assert (tmp_path / "fig" / "selection_coverage.png").stat().st_size > 1000
    # what the training poses show on one side only, or never (avh.model.sides)
    lines = capture_sides(capture, selection["train"]).lines()
    assert lines and lines[-1].startswith("held still: ")  # the performer keeps its neck still
    assert "the training poses show these bends on one side only, or never" in result.output
    assert all(f"  {line}\n" in result.output for line in lines)


def test_avh_select_selects_where_the_sides_cannot_be_checked(tiny_capture, tmp_path, monkeypatch):
    def unloadable(name):
        raise AvhError(f"{name} body: its model files are not at hand")

    monkeypatch.setattr(sides, "load_body", unloadable)
    capture, _ = tiny_capture
    args = ["select", str(capture), "--out", str(tmp_path / "sel.json"), "--train", "3", "--val", "1"]
    result = CliRunner().invoke(app, [*args, "--gap", "0"])
    assert result.exit_code == 0, result.output
    assert len(json.loads((tmp_path / "sel.json").read_text())["train"]) == 3
    assert "  not checked: anny body: its model files are not at hand\n" in result.output
