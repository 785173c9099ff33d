"""Command-line options made from the settings dataclasses (rafting/settings.py).

Every field of every table becomes `--field-name` in an argument group
named for its table ("raft settings", "net settings", ...): its help is the
field's docstring (or `help` metadata), its unit (`unit` metadata) the
metavar and part of the help, its default the dataclass's.  A bool field is
`--name/--no-name`; a pair is two numbers.  Metadata `aliases` adds
spellings; `only` names the one program that offers the field; `const` makes
the value optional (the option alone means that value).  An option
left out stays None, so it never hides what a settings file says.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import fields
from typing import Any

from rafting.settings import PARTS, Settings, build, field_docs, field_types


def field_help(cls) -> dict[str, str]:
    """Each field's help text: its `help` metadata, else its docstring."""
    docs = field_docs(cls)
    return {f.name: f.metadata.get("help") or docs.get(f.name, "") for f in fields(cls)}


def option_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_options(parser: argparse.ArgumentParser, program: str) -> None:
    """Add an option for each field of every table of Settings that
    `program` ("rafting-node", "rafting-cluster") offers."""
    for table, cls in PARTS.items():
        group = parser.add_argument_group(f"{table} settings")
        helps, types = field_help(cls), field_types(cls)
        for f in fields(cls):
            if f.metadata.get("only", program) != program or f.metadata.get("option") is False:
                continue  # not this program's, or a file's only (a list of tables)
            flags = [option_name(f.name), *f.metadata.get("aliases", ())]
            unit = f.metadata.get("unit")
            text = f"{helps[f.name]} ({_UNITS.get(unit, unit) + '; ' if unit else ''}default: {_default(f)})"
            kind, dest = types[f.name], f"{table}.{f.name}"
            if kind is bool:
                group.add_argument(*flags, dest=dest, action=argparse.BooleanOptionalAction, default=None, help=text)
            elif typing.get_origin(kind) is tuple and typing.get_args(kind)[-1:] == (Ellipsis,):
                group.add_argument(*flags, dest=dest, type=_pair, nargs="+", default=None, help=text,
                                   metavar="X,Y")
            elif typing.get_origin(kind) is tuple:
                group.add_argument(*flags, dest=dest, type=float, nargs=len(typing.get_args(kind)), default=None,
                                   help=text, metavar="V")
            elif "const" in f.metadata:  # `--web` alone means its const, `--web 8000` that value
                group.add_argument(*flags, dest=dest, type=kind, default=None, help=text, nargs="?",
                                   const=f.metadata["const"], metavar=unit.upper() if unit else None)
            else:
                group.add_argument(*flags, dest=dest, type=kind, default=None, help=text,
                                   metavar=unit.upper() if unit else None)


def _pair(text: str) -> tuple[float, float]:
    """"X,Y" (a point of --points)."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers), got {text!r}") from None
    return x, y


_UNITS = {"ms": "milliseconds", "s": "seconds", "m": "metres"}


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def from_options(args: argparse.Namespace, base: Settings = Settings()) -> Settings:
    """`base` with every option the user gave laid over it; a value a table
    refuses is a SettingsError naming the options."""
    parts = {}
    for table in PARTS:
        current = getattr(base, table)
        changes = {}
        for f in fields(current):
            value = getattr(args, f"{table}.{f.name}", None)
            if value is not None:
                changes[f.name] = tuple(value) if isinstance(value, list) else value
        where = f"the command line ({', '.join(option_name(k) for k in changes)})"
        parts[table] = build(type(current), changes, where, base=current) if changes else current
    return Settings(**parts)

