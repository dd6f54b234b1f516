"""One command-line style for every command: options built from a config dataclass.

Every field of the dataclass becomes ``--field-name`` with the field's default and the help
text of its ``Attributes:`` docstring entry. Types map as follows: ``int`` / ``float`` /
``str``; ``bool`` -> ``--flag`` / ``--no-flag``; ``X | None`` -> X, or ``none``;
``tuple[int, int]`` -> ``MIN-MAX`` (or one number N for N-N); ``tuple[X, ...]`` ->
comma-separated values; a field listed in ``choices`` -> one of them. Fields of other types
(nested configs) are left out and keep their defaults.

Bad arguments and :class:`~zerograsp_env.errors.ZeroGraspError` give one line on stderr
(``error: prog: ...``) and exit status 2, never a traceback::

    @command
    def main(argv=None) -> int:
        parser = config_parser(EvalConfig, prog="zerograsp-evaluate", description="...")
        parser.add_argument("--json", metavar="FILE.json", help="write the summary")
        args = parser.parse_args(argv)
        cfg = config_from_args(EvalConfig, args)
        ...
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import re
import shlex
import sys
import types
import typing
from collections.abc import Callable

from .errors import ZeroGraspError

__all__ = ["CliError", "add_config_arguments", "command", "command_line", "config_from_args", "config_parser", "parse_range"]


class CliError(ZeroGraspError):
    """A bad command line (the message is shown as one line)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise CliError(f"{self.prog}: {message} (see {self.prog} --help)")


def parse_range(text: str) -> tuple[int, int]:
    """``"3-4"`` -> (3, 4); ``"5"`` -> (5, 5); 1 <= MIN <= MAX."""
    parts = str(text).split("-")
    try:
        lo, hi = int(parts[0]), int(parts[-1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}") from None
    if len(parts) > 2 or lo < 1 or hi < lo:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX with 1 <= MIN <= MAX, got {text!r}")
    return lo, hi


def _attribute_docs(cls) -> dict[str, str]:
    """Field help from the ``Attributes:`` section of the class docstring (``a, b: text`` too)."""
    doc = cls.__doc__ or ""
    m = re.search(r"^\s*Attributes:\s*$(.*)", doc, re.M | re.S)
    if not m:
        return {}
    out: dict[str, str] = {}
    current: list[str] = []
    for line in m.group(1).splitlines():
        entry = re.match(r"^\s{4,8}([A-Za-z_][\w, ]*):\s*(.*)$", line)
        if entry and not line.startswith(" " * 12):
            current = [n.strip() for n in entry.group(1).split(",")]
            for n in current:
                out[n] = entry.group(2).strip()
        elif line.strip() and current:
            for n in current:
                out[n] += " " + line.strip()
        elif not line.strip() and out:
            current = []
    # Plain text for --help: drop reST roles and literal markup, escape argparse's %.
    def plain(text: str) -> str:
        text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text)
        return text.replace("``", "").replace("%", "%%")

    return {k: plain(v) for k, v in out.items()}


def _none_or(convert: Callable) -> Callable:
    def parse(text: str):
        return None if text.lower() == "none" else convert(text)

    parse.__name__ = getattr(convert, "__name__", "value")
    return parse


def _comma_list(convert: Callable) -> Callable:
    def parse(text: str):
        try:
            return tuple(convert(t.strip()) for t in text.split(",") if t.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {convert.__name__} values, got {text!r}") from None

    parse.__name__ = "list"
    return parse


def _argument(tp, default) -> dict | None:
    """argparse keyword arguments for a field type, or None when it has no CLI form."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            return None
        kw = _argument(inner[0], default)
        if kw is None or kw.get("action"):
            return kw
        kw["type"] = _none_or(kw["type"])
        return kw
    if tp is bool:
        return {"action": argparse.BooleanOptionalAction}
    if tp in (int, float, str):
        return {"type": tp}
    if origin is tuple:
        if len(args) == 2 and args == (int, int):
            return {"type": parse_range, "metavar": "MIN-MAX"}
        if len(args) == 2 and args[1] is Ellipsis and args[0] in (int, float, str):
            return {"type": _comma_list(args[0]), "metavar": "A,B,..."}
    if origin is typing.Literal:
        return {"type": type(args[0]), "choices": list(args)}
    return None


def add_config_arguments(parser: argparse.ArgumentParser, cls, exclude=(), choices: dict | None = None,
                         dest_prefix: str = "") -> None:
    """Add one option per field of the dataclass ``cls`` to ``parser`` (see the module docstring)."""
    hints = typing.get_type_hints(cls)
    docs = _attribute_docs(cls)
    choices = choices or {}
    for f in dataclasses.fields(cls):
        if f.name in exclude or not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        kw = _argument(hints[f.name], default)
        if kw is None:
            continue
        if f.name in choices:
            kw["choices"] = list(choices[f.name])
        flag = "--" + f.name.replace("_", "-")
        kw.setdefault("metavar", None if kw.get("action") or kw.get("choices") else f.name.upper())
        shown = ",".join(map(str, default)) if isinstance(default, tuple) and kw.get("metavar") == "A,B,..." else (
            "-".join(map(str, default)) if isinstance(default, tuple) else default)
        help_text = docs.get(f.name, "")
        help_text = f"{help_text} (default: {shown})" if help_text else f"default: {shown}"
        parser.add_argument(flag, dest=dest_prefix + f.name, default=default, help=help_text, **kw)


def config_parser(cls, prog: str, description: str | None = None, exclude=(), choices: dict | None = None
                  ) -> argparse.ArgumentParser:
    """An argument parser with one option per field of the dataclass ``cls``.

    Args:
        cls: The config dataclass.
        prog: Command name shown in usage and errors (the console script's name).
        description: First line of ``--help`` (default: the first line of ``cls``'s docstring).
        exclude: Field names left out of the command line.
        choices: ``{field: allowed values}`` for fields with a closed set of values.
    """
    if description is None:
        description = (cls.__doc__ or "").strip().split("\n")[0]
    parser = _Parser(prog=prog, description=description)
    add_config_arguments(parser, cls, exclude, choices)
    return parser


def config_from_args(cls, args: argparse.Namespace, dest_prefix: str = "", **overrides):
    """Build ``cls`` from the parsed options of :func:`config_parser` (plus ``overrides``).

    Field validation of the dataclass (``__post_init__``) runs here, so its errors surface as
    :class:`ZeroGraspError` / ``ValueError`` and :func:`command` turns them into one line.
    """
    values = {}
    for f in dataclasses.fields(cls):
        key = dest_prefix + f.name
        if f.init and hasattr(args, key):
            values[f.name] = getattr(args, key)
    values.update(overrides)
    return cls(**values)


def command_line(prog: str, cfg, exclude=("force",)) -> str:
    """The command line of ``prog`` that :func:`config_parser` parses back into ``cfg``.

    Every field is spelled out (``None`` ones left out), in the forms of the module docstring:
    ``--flag`` / ``--no-flag``, ``MIN-MAX`` for ``tuple[int, int]``, comma-separated tuples.

    Args:
        prog: The command's name.
        cfg: A config dataclass instance.
        exclude: Fields left out (by default ``force``, which does not change results).
    """
    hints = typing.get_type_hints(type(cfg))
    argv: list[str] = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.name in exclude or not f.init or value is None:
            continue
        flag = "--" + f.name.replace("_", "-")
        if hints[f.name] is bool:
            argv.append(flag if value else f"--no-{f.name.replace('_', '-')}")
        elif typing.get_args(hints[f.name]) == (int, int):
            argv += [flag, "-".join(map(str, value))]
        elif isinstance(value, tuple):
            argv += [flag, ",".join(map(str, value))]
        else:
            argv += [flag, str(value)]
    return f"{prog} " + shlex.join(argv)


def command(main: Callable[..., int]) -> Callable[..., int]:
    """Wrap a command's ``main(argv=None) -> int``: one-line errors, exit status 2.

    :class:`ZeroGraspError` (bad arguments included), ``ValueError`` and ``FileNotFoundError``
    print ``error: message`` on stderr and return 2; ``KeyboardInterrupt`` returns 130.
    """

    @functools.wraps(main)
    def run(argv: list[str] | None = None) -> int:
        try:
            return main(argv)
        except (ZeroGraspError, ValueError, FileNotFoundError) as exc:
            message = " ".join(str(exc).split()) or type(exc).__name__
            print(f"error: {message}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130

    return run
