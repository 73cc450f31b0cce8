"""Command-line options made from the stage configs, so that each setting is declared once.

A command names the config dataclasses it offers (:class:`Fields`); :func:`config_options` gives it one
option per field, ``--field-name``, whose help is the field's docstring with its default (and the
presets' values), and calls the command with each config built: the field's default, then the preset's
value, then the option given on the command line (:func:`avh.config.stage_config`).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from avh.config import PRESETS, stage_config
from avh.errors import AvhError, OptionError

SIMPLE = (int, float, str, bool, Path)
"""Field types an option can take (and those types or None)."""


@dataclass(frozen=True)
class Fields:
    """The fields of the config dataclass ``cls`` that a command offers, built into the keyword argument
    ``key`` of the command."""

    cls: type
    key: str
    stage: str | None = None
    """The presets' section for this config (``avh.config.PRESETS[preset][stage]``)."""
    prefix: str = ""
    """Put before each option name, e.g. ``registration-``."""
    arguments: tuple[str, ...] = ()
    """Fields given as positional arguments, in this order."""
    skip: tuple[str, ...] = ()
    """Fields the command does not offer (it sets them itself, or they are nested configs)."""
    into: tuple[str, str] | None = None
    """``(key, field)``: the built config becomes that field of the config built for ``key``."""
    aliases: dict[str, str] = field(default_factory=dict)
    """Field → another option name, e.g. ``{"resolution": "--res"}``."""

    def offered(self) -> list[dataclasses.Field]:
        return [f for f in dataclasses.fields(self.cls) if f.name not in self.skip and f.init]

    def parameter(self, f: dataclasses.Field) -> str:
        return (self.prefix + f.name).replace("-", "_")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's docstring (the string literal after it in the class body), over the class's MRO."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0]
        assert isinstance(body, ast.ClassDef)
        for node, after in zip(body.body, body.body[1:], strict=False):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant):
                    docs[node.target.id] = " ".join(str(after.value.value).split())
    return docs


def _option_type(cls: type, f: dataclasses.Field) -> Any:
    """The field's type as an option takes it: a simple type (without None)."""
    hint = typing.get_type_hints(cls)[f.name]
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else hint
    if typing.get_origin(hint) is typing.Literal:  # choices: the config checks them
        hint = str
    if hint not in SIMPLE:
        raise TypeError(f"{cls.__name__}.{f.name}: a {hint} cannot be an option; skip it or set it")
    return hint


def _default_text(group: Fields, f: dataclasses.Field) -> str:
    default = f.default if f.default is not dataclasses.MISSING else None
    text = f"default: {default}" if default is not None else ""
    if group.stage is not None:
        values = [
            f"{name} preset: {preset[group.stage][f.name]}"
            for name, preset in PRESETS.items()
            if f.name in preset.get(group.stage, {}) and preset[group.stage][f.name] != default
        ]
        text = "; ".join([text, *values] if text else values)
    return f" ({text})" if text else ""


def path(text: str) -> Path:
    """A path given on the command line; an empty one (``--out ''``, which would mean the current folder)
    is refused."""
    if not text.strip():
        raise typer.BadParameter("an empty path")
    return Path(text)


def _parameter(group: Fields, f: dataclasses.Field) -> inspect.Parameter:
    kind = _option_type(group.cls, f)
    help_text = field_docs(group.cls).get(f.name, "") + _default_text(group, f)
    name = group.parameter(f)
    parser = path if kind is Path else None
    if f.name in group.arguments:
        info: Any = typer.Argument(help=help_text, show_default=False, parser=parser)
        return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=_annotated(kind, info))
    flag = "--" + name.replace("_", "-")
    names = [f"{flag}/--no-{flag[2:]}" if kind is bool else flag]
    if f.name in group.aliases:
        names.append(group.aliases[f.name])
    required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    info = typer.Option(*names, help=help_text, show_default=False, parser=parser)
    if required:
        return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=_annotated(kind, info))
    annotation = _annotated(kind | None, info)
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation, default=None)


def _annotated(kind: Any, info: Any) -> Any:
    """``Annotated[kind, info]`` for a type known only when the program runs."""
    annotated: Any = Annotated  # subscripted with values, not written types
    return annotated[kind, info]


def config_options(
    *groups: Fields, preset: bool = False
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorate a command: its own parameters stay, each group's fields become options (arguments first,
    in order), ``--preset`` too when ``preset``; the command receives each group's config by its key and,
    if it has such parameters, ``preset`` and ``given``: the options given on the command line (key →
    field → value)."""

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        signature = inspect.signature(command, eval_str=True)
        passed = {"given", "preset"} & set(
            signature.parameters
        )  # given to the command, not options of its own
        own = [p for p in signature.parameters.values() if p.name not in _keys(groups) | passed]
        made = [(g, f, _parameter(g, f)) for g in groups for f in g.offered()]
        arguments = sorted(
            (p for g, f, p in made if f.name in g.arguments), key=lambda p: _argument_order(groups, p.name)
        )
        options = [p for g, f, p in made if f.name not in g.arguments]
        extra = []
        if preset:
            help_text = f"a preset of settings: {', '.join(PRESETS)} (default: the paper's values)"
            info = typer.Option(help=help_text, show_default=False)
            extra.append(
                inspect.Parameter(
                    "preset",
                    inspect.Parameter.KEYWORD_ONLY,
                    annotation=Annotated[str | None, info],
                    default=None,
                )
            )
        parameters = [*arguments, *own, *options, *extra]

        def wrapper(**kwargs: Any) -> Any:
            chosen = kwargs.pop("preset") if preset else None
            if "preset" in passed:
                kwargs["preset"] = chosen
            configs: dict[str, Any] = {}
            given: dict[str, dict[str, Any]] = {}
            for group in sorted(groups, key=lambda g: -_depth(groups, g)):  # nested configs first
                values = {f.name: kwargs.pop(group.parameter(f)) for f in group.offered()}
                given[group.key] = {k: v for k, v in values.items() if v is not None}
                values |= {name: configs.pop(key) for key, name in _nested(groups, group.key, configs)}
                configs[group.key] = _build(group, chosen, values)
            if "given" in passed:
                kwargs["given"] = given
            return command(**kwargs, **configs)

        wrapper.__name__, wrapper.__doc__ = command.__name__, command.__doc__
        keyword = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in parameters]
        wrapper.__dict__["__signature__"] = inspect.Signature(keyword)  # what Typer reads
        wrapper.__annotations__ = {p.name: p.annotation for p in parameters}
        return wrapper

    return decorate


def _build(group: Fields, preset: str | None, values: dict[str, Any]) -> Any:
    """The group's config from its defaults, the preset's values and ``values``; a value the config
    refuses raises an :class:`AvhError` that names the option."""
    try:
        if group.stage is None:
            return group.cls(**{k: v for k, v in values.items() if v is not None})
        return stage_config(group.cls, group.stage, preset, **values)
    except OptionError as exc:
        offered = {f.name: f for f in group.offered()}
        if exc.field not in offered:
            raise
        f = offered[exc.field]
        name = group.parameter(f)
        option = (
            name.upper()
            if f.name in group.arguments
            else group.aliases.get(f.name, "--" + name.replace("_", "-"))
        )
        raise AvhError(f"{option}: {exc.problem}") from None


def _depth(groups: tuple[Fields, ...], group: Fields) -> int:
    """How deep ``group``'s config is nested: 0 for a top-level one."""
    parent = next((g for g in groups if group.into is not None and g.key == group.into[0]), None)
    return 0 if parent is None else 1 + _depth(groups, parent)


def _keys(groups: tuple[Fields, ...]) -> set[str]:
    return {g.key for g in groups}


def _argument_order(groups: tuple[Fields, ...], name: str) -> int:
    order = [g.parameter(f) for g in groups for a in g.arguments for f in g.offered() if f.name == a]
    return order.index(name)


def _nested(groups: tuple[Fields, ...], key: str, configs: dict[str, Any]) -> list[tuple[str, str]]:
    """The (key, field) of the configs already built that go into the config built for ``key``."""
    return [
        (g.key, g.into[1]) for g in groups if g.into is not None and g.into[0] == key and g.key in configs
    ]
