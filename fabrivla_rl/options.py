"""Command-line options generated from a request dataclass, so that each option is declared once.

A field's type gives the option's type, its default the option's default, and
``field(metadata=setting("help text"))`` its help (plus, where the flag is not the field's name
with dashes, ``flag=``). Fields without a default become required options. The CLI builds the
request from the parsed arguments with :func:`request_from`; errors the request raises name
the *setting* (``ConfigurationError(..., settings=("dev",))``) and the CLI writes the flag
(:func:`flag_message`). Hand-written rather than a library such as ``tyro`` because the CLI
keeps argparse (its documented syntax, one-line errors, subcommands) and adds ~80 lines.

Examples:
    >>> import argparse
    >>> from dataclasses import dataclass, field
    >>> @dataclass
    ... class Request:
    ...     out: str = field(metadata=setting("where it goes"))
    ...     episodes: int = field(default=10, metadata=setting("episodes per task"))
    >>> parser = argparse.ArgumentParser()
    >>> add_options(parser, Request)
    >>> request_from(Request, parser.parse_args(["--out", "runs/x"]))
    Request(out='runs/x', episodes=10)
"""

from __future__ import annotations

import argparse
import re
import types
import typing
from dataclasses import MISSING, fields

__all__ = ["add_options", "flag_message", "request_from", "setting"]


def setting(
    help: str = "", *, flag: str | None = None, metavar: str | None = None, choices=None, command_default=MISSING
) -> dict:
    """Field metadata for :func:`add_options`: the help text and, where needed, the flag's own name.

    ``command_default``: the option's default where it differs, on purpose, from the field's (a
    library caller's ``workers=1`` runs in-process; the commands use both cores).
    """
    return {"help": help, "flag": flag, "metavar": metavar, "choices": choices, "command_default": command_default}


def flag_of(cls, name: str) -> str:
    """The command-line flag of the setting ``name`` of ``cls``."""
    meta = next((f.metadata for f in fields(cls) if f.name == name), {})
    return meta.get("flag") or "--" + name.replace("_", "-")


def _comma_tuple(text: str) -> tuple[str, ...] | None:
    return tuple(part for part in text.split(",") if part) or None


def _argument(kind, default) -> dict:
    """argparse keywords for a field of type ``kind`` (``X | None`` is ``X`` with a ``None`` default)."""
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        kind = args[0]
    if kind is bool:
        return {"action": argparse.BooleanOptionalAction if default is True else "store_true"}
    if typing.get_origin(kind) is tuple:
        return {"type": _comma_tuple}
    if kind in (int, float, str):
        return {"type": kind}
    raise TypeError(f"no command-line option for a field of type {kind}")


def add_options(parser: argparse.ArgumentParser, cls, *, skip: tuple[str, ...] = ()) -> None:
    """An option per init field of the dataclass ``cls`` (except ``skip``), with its default and help."""
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if not f.init or f.name in skip:
            continue
        meta, kwargs = f.metadata, _argument(hints[f.name], f.default)
        help_text = meta.get("help", "")
        if f.default is MISSING and f.default_factory is MISSING:
            kwargs["required"] = True
        else:
            default = f.default if f.default is not MISSING else f.default_factory()
            if meta.get("command_default", MISSING) is not MISSING:
                default = meta["command_default"]
            kwargs["default"] = default
            if default not in (None, False, True, "") and "default" not in help_text:
                shown = ",".join(default) if isinstance(default, tuple) else default
                help_text = f"{help_text} (default {shown})" if help_text else f"default {shown}"
        for key in ("metavar", "choices"):
            if meta.get(key) is not None:
                kwargs[key] = list(meta[key]) if key == "choices" else meta[key]
        parser.add_argument(flag_of(cls, f.name), dest=f.name, help=help_text or None, **kwargs)


def request_from(cls, args: argparse.Namespace, *, skip: tuple[str, ...] = (), **overrides):
    """The dataclass ``cls`` built from the parsed ``args`` (its own fields, except ``skip``) and ``overrides``."""
    values = {
        f.name: getattr(args, f.name) for f in fields(cls) if f.init and f.name not in skip and hasattr(args, f.name)
    }
    return cls(**{**values, **overrides})


def flag_message(message: str, settings: tuple[str, ...], cls) -> str:
    """``message`` with the first mention of each named setting of ``cls`` written as its command-line flag."""
    for name in settings:
        message = re.sub(rf"(?<![\w-]){re.escape(name)}(?![\w-])", flag_of(cls, name), message, count=1)
    return message
