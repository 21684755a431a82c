"""Command-line options generated from a command's pydantic model: one declaration per job.

A field ``trials: int = Field(100, ge=1, description=…)`` is ``--trials`` with that help and
default, and the value is checked by the model itself, so the command line and the REST API
accept and refuse the same things. The rules:

- every field is ``--field-name`` (``Cli(positional=True)``: an argument by position);
- a bool is ``--flag`` (off by default) or ``--flag`` / ``--no-flag`` (on by default); a
  ``Literal`` offers its choices; a list is comma-separated or repeated (``--seeds 0,1``);
- a field marked :class:`Under` names something in the workspace (``HOME/models/NAME``): the
  API takes the name alone, the command line also a path (:func:`resolve`);
- what a run writes and how it reports are not the command's fields but its run options:
  ``--json`` (one JSON document on stdout), ``--out PATH`` and ``--progress bar|json``, added
  by :func:`add_command` where the model's :class:`RunOptions` says.

:func:`to_argv` is the inverse: the job runner turns a validated request into the same command
line a person would type.
"""

from __future__ import annotations

import argparse
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol, TypeVar, cast, get_args, get_origin

from pydantic import BaseModel, ValidationError, create_model
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class Cli:
    """How a field differs on the command line from the default rule."""

    positional: bool = False
    metavar: str | None = None


@dataclass(frozen=True)
class Under:
    """A name of something under ``HOME/folder``: ``pattern`` places it (``{}.json``, or
    ``{}/calibration.json`` inside a dataset); ``keywords`` are values that name no file
    (``auto``, a built-in scene). On the command line the value may also be a path."""

    folder: str
    pattern: str = "{}"
    keywords: tuple[str, ...] = ()


@dataclass(frozen=True)
class Output:
    """The command's ``--out``: what it writes there, and whether it must be given."""

    help: str
    required: bool = False


@dataclass(frozen=True)
class RunOptions:
    """The run options a command takes besides its fields: what it writes, how it reports."""

    out: Output | None = None
    progress: str | None = None  # the help of --progress; None: the command has none
    record_dir: bool = False  # --record-dir DIR: where the command's recordings go
    json: bool = True  # --json: the result as one JSON document (a server has none)


def resolve(home: Path, value: str | None, under: Under) -> str | None:
    """A workspace name made a path (``HOME/models/NAME``), a path or keyword kept as given."""
    if value is None or value in under.keywords:
        return value
    if "/" in value or Path(value).exists():
        return value
    return str(home / under.folder / under.pattern.format(value))


def _metadata(info: FieldInfo) -> list[Any]:
    """The field's annotations, those of an optional ``Annotated[…] | None`` included."""
    inner = [
        m
        for arg in get_args(info.annotation)
        if get_origin(arg) is Annotated
        for m in arg.__metadata__
    ]
    return [*info.metadata, *inner]


def marker(info: FieldInfo, kind: type) -> Any:
    """The field's :class:`Cli` or :class:`Under` marker, if it has one."""
    return next((m for m in _metadata(info) if isinstance(m, kind)), None)


def _bare(annotation: Any) -> Any:
    """``X | None`` → ``X``."""
    if get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _help(info: FieldInfo) -> str:
    """The field's description (or its type's), and its default where it says something."""
    described = (m.description for m in _metadata(info) if isinstance(m, FieldInfo))
    text = info.description or next((d for d in described if d), "")
    default = info.default
    if not (info.is_required() or default is None or default is False or default == []):
        if default is not PydanticUndefined:
            text += f" (default: {_text(default)})"
    return text.strip()


def _text(value: Any) -> str:
    if value is True:
        return "on"
    if isinstance(value, list):
        return ",".join(map(str, value))
    return str(value)


def _items(text: str) -> list[str]:
    """``a,b`` → [a, b] (the model checks each item)."""
    return [t.strip() for t in text.split(",")]


class Adds(Protocol):
    """What arguments are added to: a parser, or a group of one."""

    def add_argument(self, *names: str, **options: Any) -> argparse.Action: ...


def _add_field(parser: Adds, name: str, info: FieldInfo) -> None:
    cli = marker(info, Cli) or Cli()
    kind = _bare(info.annotation)
    options: dict[str, Any] = {"help": _help(info), "default": argparse.SUPPRESS}
    if cli.metavar:
        options["metavar"] = cli.metavar
    if get_origin(kind) is Literal:
        options["choices"] = [str(c) for c in get_args(kind)]
    if kind is bool:  # off by default: --flag; on by default: --flag / --no-flag
        options["action"] = (
            "store_true" if info.default is False else argparse.BooleanOptionalAction
        )
    elif get_origin(kind) is list:
        options |= {"action": "extend", "type": _items}
    if cli.positional:
        del options["default"]
        parser.add_argument(name, **options)
        return
    required = info.is_required() and kind is not bool
    parser.add_argument(_flag(name), required=required, **options)


def cli_model(model: type[BaseModel]) -> type[BaseModel]:
    """``model`` with its workspace names widened to any string, so that the command line may
    give a path where the API takes a name; every other check (ranges, choices, the model's
    own validators) is the model's."""
    widened: dict[str, Any] = {  # name → (annotation, default), as create_model takes them
        name: (Annotated[str | None if not info.is_required() else str, under], info.default)
        for name, info in model.model_fields.items()
        if (under := marker(info, Under))
    }
    if not widened:
        return model
    return create_model(model.__name__, __base__=model, **widened)


def add_fields(parser: Adds, model: type[BaseModel]) -> None:
    """The model's fields as ``parser``'s arguments (``kind`` is the job's, not an option)."""
    for name, info in model.model_fields.items():
        if name != "kind":
            _add_field(parser, name, info)


def add_command(
    parser: argparse.ArgumentParser, model: type[BaseModel], run: RunOptions
) -> argparse.ArgumentParser:
    """The model's fields and the run options as ``parser``'s arguments."""
    add_fields(parser, model)
    if run.json:
        parser.add_argument("--json", action="store_true", help="the result as one JSON document")
    if run.out:
        parser.add_argument(
            "--out", type=Path, required=run.out.required, default=None, help=run.out.help
        )
    if run.progress:
        parser.add_argument("--progress", choices=["bar", "json"], default="bar", help=run.progress)
    if run.record_dir:
        parser.add_argument(
            "--record-dir",
            type=Path,
            default=None,
            metavar="DIR",
            help="where the recordings go (default: HOME/recordings/COMMAND-TIME)",
        )
    parser.set_defaults(model=model)
    return parser


class InvalidOptions(ValueError):
    """Options the command's model refuses, said by flag name in one line each."""


def parse_model(model: type[M], args: argparse.Namespace) -> M:
    """The command's model from the parsed options (only those given: the rest take the
    model's defaults)."""
    given = {k: v for k, v in vars(args).items() if k in model.model_fields}
    try:
        return cast(M, cli_model(model).model_validate(given))  # a subclass of ``model``
    except ValidationError as e:
        lines = []
        for err in e.errors():
            where = _flag(str(err["loc"][0])) if err["loc"] else "options"
            lines.append(f"{where}: {err['msg'].removeprefix('Value error, ')}")
        raise InvalidOptions("; ".join(lines)) from None


def to_argv(request: BaseModel) -> list[str]:
    """The command line of a validated request: every field but ``kind``, None left out."""
    argv: list[str] = []
    for name, info in type(request).model_fields.items():
        value = getattr(request, name)
        if name == "kind" or value is None:
            continue
        cli = marker(info, Cli) or Cli()
        if cli.positional:
            argv.append(str(value))
        elif isinstance(value, bool) and (value or info.default is not False):
            argv.append(_flag(name) if value else "--no-" + name.replace("_", "-"))
        elif isinstance(value, bool):
            continue
        elif isinstance(value, list):
            argv += [_flag(name), _text(value)]
        else:
            argv += [_flag(name), str(value)]
    return argv
