"""Reading Loom's YAML files with line numbers: the one reader of project files and register maps.

Files are composed into PyYAML's node tree (which keeps every node's line) and read
node by node, so each problem is a :class:`loom.ProjectError` naming the file, the
line and what is wrong.  A loader subclasses :class:`YamlReader` and adds the
readers of its own sections.

Before a text is composed, :func:`check_limits` reads its events (linear, with
libyaml when it is installed) and refuses a text longer than :data:`MAX_CHARS`,
nested deeper than :data:`MAX_DEPTH`, with a recursive alias, or whose aliases
stand for more than :data:`MAX_ALIASED_NODES` nodes: nine nested aliases of a
few hundred bytes ("billion laughs") expand to a billion strings.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

import yaml

from ._exceptions import ProjectError

Entries = dict[str, tuple[yaml.nodes.Node, yaml.nodes.Node]]

#: The longest YAML text read, in characters.
MAX_CHARS = 4_000_000
#: The deepest nesting of mappings and lists.
MAX_DEPTH = 64
#: The most nodes the aliases of one text may stand for, counted as if each were written out.
MAX_ALIASED_NODES = 10_000

_EventLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class LimitExceeded(Exception):  # noqa: N818 - internal, always turned into a Loom error naming the file
    """A YAML text beyond the limits: ``line`` (1-based, or None) and ``what`` is wrong."""

    def __init__(self, line: int | None, what: str) -> None:
        super().__init__(what)
        self.line = line
        self.what = what


def check_limits(text: str, *, max_chars: int = MAX_CHARS) -> None:
    """LimitExceeded unless ``text`` is within the limits above; a syntax error is left to the composer."""
    if len(text) > max_chars:
        raise LimitExceeded(None, f"the text is {len(text)} characters long, more than {max_chars}")
    stack: list[list] = []  # per open collection: [anchor, nodes it stands for]
    sizes: dict[str, int] = {}
    aliased = 0
    try:
        for event in yaml.parse(text, Loader=_EventLoader):
            at = event.start_mark.line + 1 if event.start_mark else None
            if isinstance(event, yaml.CollectionStartEvent):
                if len(stack) >= MAX_DEPTH:
                    raise LimitExceeded(at, f"mappings and lists nested more than {MAX_DEPTH} deep")
                stack.append([event.anchor, 1])
                continue
            if isinstance(event, yaml.CollectionEndEvent):
                anchor, count = stack.pop()
                if anchor is not None:
                    sizes[anchor] = count
            elif isinstance(event, yaml.ScalarEvent):
                count = 1
                if event.anchor is not None:
                    sizes[event.anchor] = 1
            elif isinstance(event, yaml.AliasEvent):
                if any(open_anchor == event.anchor for open_anchor, _ in stack):
                    raise LimitExceeded(at, f"the alias *{event.anchor} refers to a mapping or list that holds it")
                count = sizes.get(event.anchor, 1)
                aliased += count
                if aliased > MAX_ALIASED_NODES:
                    raise LimitExceeded(at, f"the aliases stand for more than {MAX_ALIASED_NODES} nodes "
                                            f"(*{event.anchor} alone for {count})")
            else:
                continue
            if stack:
                stack[-1][1] += count
    except yaml.YAMLError:
        return


def safe_load(text: str, *, max_chars: int = MAX_CHARS) -> Any:
    """``yaml.safe_load`` within the limits; LimitExceeded or yaml.YAMLError."""
    check_limits(text, max_chars=max_chars)
    try:
        return yaml.safe_load(text)
    except RecursionError:
        raise LimitExceeded(None, "nested too deeply") from None


def line(node: yaml.nodes.Node) -> int:
    """The 1-based line a node starts on."""
    return node.start_mark.line + 1


def hint(name: str, candidates: Any) -> str:
    """" (did you mean a or b?)" for close matches of ``name``, else ""."""
    close = difflib.get_close_matches(name, list(candidates), n=3)
    return f" (did you mean {' or '.join(close)}?)" if close else ""


def read_text(path: str | Path, what: str) -> str:
    """The file's text; ProjectError naming ``what`` ("project file", "register map") if unreadable."""
    file = str(path)
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ProjectError(file, None, f"cannot read the {what}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ProjectError(file, None, f"the {what} is not UTF-8 text: {exc.reason}") from exc


class YamlReader:
    """Node-by-node reading of one file; every error names ``file`` and the node's line."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.constructor = yaml.constructor.SafeConstructor()

    def error(self, where: yaml.nodes.Node | int | None, what: str) -> ProjectError:
        at = line(where) if isinstance(where, yaml.nodes.Node) else where
        return ProjectError(self.file, at, what)

    def compose(self, text: str, what: str) -> yaml.nodes.Node:
        """The root node of ``text``; ProjectError with the line of a syntax error, or if empty."""
        try:
            check_limits(text)
            root = yaml.compose(text, Loader=yaml.SafeLoader)
        except LimitExceeded as exc:
            raise self.error(exc.line, f"the {what} is too large: {exc.what}") from None
        except RecursionError:
            raise self.error(None, f"the {what} is too large: nested too deeply") from None
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            problem = exc.problem or exc.context or "not YAML"
            raise self.error(mark.line + 1 if mark else None, f"YAML syntax error: {problem}") from None
        except yaml.YAMLError as exc:
            raise self.error(None, f"YAML syntax error: {exc}") from None
        if root is None:
            raise self.error(None, f"the {what} is empty")
        return root

    def mapping(self, node: yaml.nodes.Node, where: str, allowed: tuple[str, ...] | None,
                required: tuple[str, ...] = (), *, noun: str = "key") -> Entries:
        """The entries of a mapping node by key; checks duplicates, unknown and missing keys.

        ``noun`` names the keys in the duplicate message ("model glass is declared twice").
        """
        prefix = f"{where}: " if where else ""
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, f"{prefix}expected a mapping, got {self.describe(node)}")
        entries: Entries = {}
        for key, value in node.value:
            if not isinstance(key, yaml.ScalarNode):
                raise self.error(key, f"{prefix}a key must be text")
            name = key.value
            if name in entries:
                first = line(entries[name][0])
                said = f"key {name} appears" if noun == "key" else f"{noun} {name} is declared"
                raise self.error(key, f"{prefix}{said} twice (first at line {first})")
            if allowed is not None and name not in allowed:
                raise self.error(key, f"{prefix}unknown key {name}{hint(name, allowed)}; "
                                      f"expected {', '.join(allowed)}")
            entries[name] = (key, value)
        missing = [k for k in required if k not in entries]
        if missing:
            raise self.error(node, f"{prefix}missing required key{'s' if len(missing) > 1 else ''} "
                                   f"{', '.join(missing)}")
        return entries

    @staticmethod
    def describe(node: yaml.nodes.Node) -> str:
        """A node as a message shows it: "a mapping", "a list", "nothing" or its text."""
        if isinstance(node, yaml.MappingNode):
            return "a mapping"
        if isinstance(node, yaml.SequenceNode):
            return "a list"
        if node.tag == "tag:yaml.org,2002:null":
            return "nothing"
        return repr(node.value)

    def value(self, node: yaml.nodes.Node) -> Any:
        """The plain Python value of a node."""
        return self.constructor.construct_object(node, deep=True)

    def text(self, node: yaml.nodes.Node, where: str) -> str:
        """A non-empty scalar's text, stripped."""
        if not isinstance(node, yaml.ScalarNode) or node.tag == "tag:yaml.org,2002:null" or not node.value.strip():
            raise self.error(node, f"{where}: expected text, got {self.describe(node)}")
        return node.value.strip()
