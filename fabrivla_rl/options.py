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
    """The command-line flag of the setting ``name`` of ``cls`` (``None``: the name with dashes)."""
    meta = next((f.metadata for f in fields(cls) if f.name == name), {}) if cls is not None else {}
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


def read_settings_file(path, what: str = "settings file") -> dict:
    """A JSON (or, with PyYAML, YAML) mapping of settings: a config file or a study plan."""
    import json
    from pathlib import Path

    from fabrivla_rl.errors import ConfigurationError

    path = Path(path)
    try:
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            import yaml  # only YAML files need it

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except ImportError:
        raise ConfigurationError(f"{path}: YAML files need PyYAML (pip install pyyaml); or write it as JSON") from None
    except (OSError, ValueError) as err:
        raise ConfigurationError(f"cannot read the {what} {path}: {err}") from err
    if not isinstance(data, dict):
        raise ConfigurationError(f"{path}: a {what} is a mapping of settings")
    return data


#: Commands that take ``--config-file`` and ``--print-config``.
CONFIG_FILE_COMMANDS = ("train", "collect", "eval", "demo")
_NOT_SETTINGS = {"help", "config_file", "print_config", "run", "request", "command"}


def add_config_file_options(parser: argparse.ArgumentParser) -> None:
    """``--config-file FILE`` (JSON or YAML settings; flags given on the command line win) and ``--print-config``."""
    parser.add_argument(
        "--config-file",
        metavar="FILE",
        default=None,
        help="settings from a JSON or YAML file, keyed by option name (flags on the command line win)",
    )
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective settings as JSON (a file --config-file reads) and exit",
    )


def settings_of(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The command's settings: its options by destination name (what a config file's keys are)."""
    return {a.dest: a for a in parser._actions if a.dest not in _NOT_SETTINGS and a.default is not argparse.SUPPRESS}


def effective_settings(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """The parsed settings of the command, JSON-ready (tuples as lists)."""
    return {
        name: list(value) if isinstance(value, tuple) else value
        for name in settings_of(parser)
        if not callable(value := getattr(args, name, None))
    }


def apply_config_file(parser: argparse.ArgumentParser, path: str) -> None:
    """Make the file's settings the command's defaults (so flags still win); refuses unknown keys in one line."""
    from fabrivla_rl.errors import ConfigurationError

    values = read_settings_file(path, "config file")
    known = settings_of(parser)
    values = {key.lstrip("-").replace("-", "_"): value for key, value in values.items()}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigurationError(
            f"{path}: unknown setting(s) {', '.join(unknown)}; this command's are {', '.join(sorted(known))}"
        )
    for name in values:
        known[name].required = False  # given by the file
    parser.set_defaults(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
