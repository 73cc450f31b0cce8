"""The package's layers import downwards only (docs/architecture.md): a module may import its own
package and the layers below it, never above. The synthetic performer is reached from above only
through its truth oracle (``avh.synthetic.oracle``), except by the commands that make a capture."""

import ast
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parents[1] / "src" / "avh"
LAYERS = [
    {"errors", "checks", "storage", "lock", "resume", "config", "parallel", "clock"},
    {"geometry"},
    {"body"},
    {"render"},
    {"capture"},
    {"synthetic"},
    {"fit"},
    {"bake"},
    {"dataset"},
    {"model"},
    {"avatar"},
    {"report"},
    {"viewer", "cli_errors", "cli_options", "demo", "cli", "__main__", "__init__"},
]
"""Bottom first: each set is a layer of top-level modules or packages of ``avh``."""
SYNTHETIC_USERS = {"demo", "cli"}
"""Above the synthetic performer, only these may import more of it than its oracle."""


def layer_of(part: str) -> int:
    for index, names in enumerate(LAYERS):
        if part in names:
            return index
    raise AssertionError(f"avh.{part} is in no layer: add it to LAYERS and docs/architecture.md")


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every ``avh`` import of a source file, at any depth (lazy imports too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "avh":
            found += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "avh"]
    return found


def violations() -> list[str]:
    bad = []
    for path in sorted(SOURCE.rglob("*.py")):
        own = path.relative_to(SOURCE).with_suffix("").parts[0]
        for line, module in imports(path):
            parts = module.split(".")
            if len(parts) < 2 or parts[1] == own:
                continue
            target = parts[1]
            if target in {p.stem for p in SOURCE.glob("*.py")} | {
                p.name for p in SOURCE.iterdir() if p.is_dir()
            }:
                if layer_of(target) > layer_of(own):
                    bad.append(f"{path.relative_to(SOURCE)}:{line} imports {module} (a layer above)")
                elif target == "synthetic" and own not in SYNTHETIC_USERS and parts[2:3] != ["oracle"]:
                    bad.append(f"{path.relative_to(SOURCE)}:{line} imports {module} (only the oracle)")
    return bad


def test_every_import_goes_down_a_layer():
    assert violations() == []


def test_every_module_is_in_a_layer():
    for path in SOURCE.iterdir():
        if path.suffix == ".py" or (path.is_dir() and (path / "__init__.py").exists()):
            layer_of(path.stem if path.suffix == ".py" else path.name)


@pytest.mark.parametrize(
    "source, message",
    [
        ("from avh.report.page import run\n", "a layer above"),
        ("import avh.avatar.animate\n", "a layer above"),
        ("def f():\n    from avh.synthetic.capture import run\n", "only the oracle"),
    ],
)
def test_the_check_finds_an_upward_import(tmp_path, monkeypatch, source, message):
    fake = tmp_path / "avh"
    (fake / "model").mkdir(parents=True)
    for name in ("report", "avatar", "synthetic"):
        (fake / name).mkdir()
        (fake / name / "__init__.py").write_text("")
    (fake / "model" / "__init__.py").write_text("")
    (fake / "model" / "bad.py").write_text(source)
    monkeypatch.setitem(globals(), "SOURCE", fake)
    assert any(message in v for v in violations())
