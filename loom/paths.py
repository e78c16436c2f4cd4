"""Parameter paths: ``"model.parameter"``, the one way Loom names a parameter.

A path is a model's instance name in the project and one of its parameters'
names, both identifiers, joined by one dot.  :func:`parse_path` is the one
parser: every file reader (project files, scenarios, register maps) and every
entry point checks a path with it.  Inside Loom, paths it made itself are kept as
strings (they are dictionary keys on the hot path) and taken apart with
:func:`split_path`, which trusts them.
"""

from __future__ import annotations

from typing import NamedTuple

from ._exceptions import ValidationError


class ParameterPath(NamedTuple):
    """``model.name``; ``str()`` gives the path as written."""

    model: str
    name: str

    def __str__(self) -> str:
        return f"{self.model}.{self.name}"


def parse_path(text: str) -> ParameterPath:
    """The path ``text`` names; ValidationError if it is not ``model.parameter``."""
    model, dot, name = text.partition(".") if isinstance(text, str) else ("", "", "")
    if not (dot and model.isidentifier() and name.isidentifier()):
        raise ValidationError([f"{text!r} is not a model.parameter path"])
    return ParameterPath(model, name)


def is_path(text: str) -> bool:
    """Whether ``text`` is a well-formed ``model.parameter`` path."""
    model, dot, name = text.partition(".")
    return bool(dot) and model.isidentifier() and name.isidentifier()


def split_path(path: str) -> ParameterPath:
    """``path`` taken apart without checks: for paths Loom made itself."""
    model, _, name = path.partition(".")
    return ParameterPath(model, name)
