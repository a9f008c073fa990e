"""Command-line flags generated from a config dataclass, decoded back into it by draccus.

Every init field of the dataclass (and of a nested dataclass, as ``--env.resolution``) becomes a
flag spelled with underscores or dashes (``--batch_size 8`` or ``--batch-size=8``); its help is
the field's comment (read by draccus, as lerobot's configs are) and its default is the field's,
or the one ``defaults`` gives (a profile's sizes). List fields take several values
(``--policies expert random``, ``--tasks 0-3``, or YAML ``--tasks '[0, 1]'``); a bool field is
``--force``, ``--force false`` or ``--no-force``. The given values are merged over ``defaults``
and decoded with ``draccus.decode``, so types, nesting and errors are draccus's.

Example:
    >>> from dataclasses import dataclass, field
    >>> @dataclass
    ... class Job:
    ...     tasks: list[int] = field(default_factory=lambda: [0])  # task ids
    ...     steps: int = 10  # training steps
    ...     force: bool = False  # even if done
    >>> parse_flags(Job, ["--tasks", "0-2", "--steps=5", "--force"], prog="job")
    Job(tasks=[0, 1, 2], steps=5, force=True)
    >>> parse_flags(Job, [], prog="job", defaults={"steps": 20})
    Job(tasks=[0], steps=20, force=False)
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from pathlib import Path
from types import NoneType, UnionType
from typing import Any

import draccus
import yaml
from draccus.wrappers.docstring import get_attribute_docstring


def parse_ints(text: str) -> list[int]:
    """``"0,1,2"``, ``"0-3"`` or a mix (``"0-2,5"``) as a list of integers, without repeats.

    >>> parse_ints("0-2,5,1")
    [0, 1, 2, 5]
    """
    out: list[int] = []
    for part in filter(None, (p.strip() for p in str(text).split(","))):
        try:
            a, dash, b = part.partition("-") if not part.startswith("-") else (part, "", "")
            out.extend(range(int(a), int(b) + 1) if dash else [int(a)])
        except ValueError:
            raise ValueError(f"cannot read integers from {text!r}; write e.g. 0,1,2 or 0-3") from None
    if not out:
        raise ValueError(f"no integers in {text!r}")
    return list(dict.fromkeys(out))


def field_help(cls: type, name: str) -> str:
    """A dataclass field's inline comment (or the docstring under it), as draccus reads it; ''
    without one (a comment on the line above heads a group of fields, so it is not used)."""
    try:
        doc = get_attribute_docstring(cls, name)
    except (OSError, TypeError):  # no source (a class made at run time)
        return ""
    return (doc.comment_inline or doc.docstring_below or "").strip()


def _strip_optional(tp) -> tuple[Any, bool]:
    args = typing.get_args(tp)
    if (typing.get_origin(tp) in (typing.Union, UnionType)) and NoneType in args:
        rest = [a for a in args if a is not NoneType]
        return (rest[0] if len(rest) == 1 else typing.Union[tuple(rest)]), True
    return tp, False


def _flag_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, bool, dataclasses.Field, type]]:
    """(dotted name, type, optional, field, owning class) of every init field, nested flattened."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, optional = _strip_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            out.extend(_flag_fields(tp, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", tp, optional, f, cls))
    return out


def _is_list(tp) -> bool:
    return typing.get_origin(tp) in (list, tuple)


def _element(tp):
    args = [a for a in typing.get_args(tp) if a is not Ellipsis]
    return args[0] if args else str


def _default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _nested_get(d: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return dataclasses.MISSING
        d = d[part]
    return d


def _nested_set(d: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for part in parents:
        d = d.setdefault(part, {})
    d[last] = value


def _show(value) -> str:
    if isinstance(value, (list, tuple)):
        return " ".join(map(str, value)) or "(none)"
    return str(value)


def build_parser(cls: type, prog: str, defaults: dict | None = None, description: str | None = None, epilog: str | None = None) -> argparse.ArgumentParser:
    """An argparse parser with one flag per field of ``cls`` (see the module docstring).

    ``cls`` may set ``positional`` (field names given without a flag), ``aliases`` (old flag
    name -> field) and ``negations`` (flag -> bool field it sets to false) as class attributes."""
    defaults = defaults or {}
    positional = getattr(cls, "positional", ())
    aliases: dict[str, str] = getattr(cls, "aliases", {})
    negations: dict[str, str] = getattr(cls, "negations", {})
    parser = argparse.ArgumentParser(prog=prog, description=description or (cls.__doc__ or "").strip(), epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    for dotted, tp, optional, f, owner in _flag_fields(cls):
        default = _nested_get(defaults, dotted)
        default = _default_of(f) if default is dataclasses.MISSING else default
        comment = field_help(owner, f.name)
        shown = "required" if default is dataclasses.MISSING else f"default: {_show(default)}"
        help_text = (comment if "default" in comment and default is None else f"{comment} ({shown})" if comment else shown).replace("%", "%%")
        if dotted in positional:
            parser.add_argument(dotted, nargs=None if default is dataclasses.MISSING else "?", default=argparse.SUPPRESS, help=help_text)
            continue
        names = [n for name in [dotted, *[a for a, target in aliases.items() if target == dotted]] for n in (name, name.replace("_", "-"))]
        flags = list(dict.fromkeys(f"-{n}" if len(n) == 1 else f"--{n}" for n in names))
        if tp is bool:
            parser.add_argument(*flags, dest=dotted, nargs="?", const="true", default=argparse.SUPPRESS, metavar="true|false", help=help_text)
            off = [f"--no-{dotted.replace('_', '-')}", f"--no_{dotted}", *[f"--{n}" for n, target in negations.items() if target == dotted]]
            parser.add_argument(*dict.fromkeys(off), dest=dotted, action="store_const", const="false", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        elif _is_list(tp):
            parser.add_argument(*flags, dest=dotted, nargs="*", action="extend", default=argparse.SUPPRESS, metavar=getattr(_element(tp), "__name__", "VALUE").upper(), help=help_text)
        else:
            parser.add_argument(*flags, dest=dotted, default=argparse.SUPPRESS, metavar=getattr(tp, "__name__", "VALUE").upper(), help=help_text)
    return parser


def _raw_value(tokens, tp, optional: bool):
    """What the user typed for one field, as the value draccus decodes."""
    if isinstance(tokens, str):
        if optional and tokens.lower() in ("none", "null"):
            return None
        return tokens.lower() if tp is bool else tokens
    if len(tokens) == 1 and tokens[0].lstrip().startswith("["):
        return yaml.safe_load(tokens[0])
    if not tokens and optional:
        return None
    if _element(tp) is int:
        return [t for tok in tokens for t in parse_ints(tok)]
    return list(tokens)


def _decode(cls: type, values: dict):
    try:
        return draccus.decode(cls, values)
    except draccus.utils.DecodingError as err:  # a value of the wrong type, a missing field
        raise ValueError(str(err).strip()) from None
    except draccus.utils.ParsingError as err:  # the config's own check (__post_init__) refused
        raise (err.__cause__ if isinstance(err.__cause__, ValueError) else ValueError(str(err))) from None


def parse_flags(cls: type, argv: list[str], prog: str, defaults: dict | None = None, epilog: str | None = None):
    """Parse ``argv`` into ``cls``: given flags over ``defaults`` over the field defaults.
    Bad values raise ``ValueError``; ``--help`` prints the flags and exits (``SystemExit``)."""
    parser = build_parser(cls, prog, defaults, epilog=epilog)
    given = vars(parser.parse_args(argv))
    types = {dotted: (tp, optional) for dotted, tp, optional, _, _ in _flag_fields(cls)}
    values = _to_plain(defaults or {})
    for dotted, tokens in given.items():
        tp, optional = types[dotted]
        _nested_set(values, dotted, _raw_value(tokens, tp, optional))
    return _decode(cls, values)


def _to_plain(value):
    """Defaults as draccus input: dataclasses as dicts, tuples as lists, paths as strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value
