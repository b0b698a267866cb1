"""YAML files read with line numbers: every value is a ``Node`` that knows its file, line and path.

Validation happens as code reads: ``node["gains"].as_float()`` raises a one-line ``ConfigError``
``file:line: path: message`` on a missing key or a wrong type; ``check_keys`` rejects unknown keys.
Values are built by ``yaml.safe_load``'s constructor, so nothing but plain data is accepted.

Bad input ends in a ``ConfigError`` too, quickly: a file above ``MAX_FILE_BYTES``, aliases that
expand to more than ``MAX_ALIAS_NODES`` nodes beyond the written ones (an alias bomb), merge keys
that build more than that many pairs, nesting deeper than ``MAX_DEPTH``, an alias inside itself,
and scalars Python cannot hold (``2001-02-30``, an integer of 5000 digits).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

import yaml

from hil.errors import ConfigError

_MISSING = object()

#: Larger files are refused before they are parsed [bytes].
MAX_FILE_BYTES = 1 << 20
#: Nodes that aliases may add to a document beyond those written in it.
MAX_ALIAS_NODES = 10_000
#: Mappings and lists nested deeper than this are refused.
MAX_DEPTH = 100


class Node:
    """A YAML value with where it came from."""

    def __init__(self, value: Any, *, file: str, line: int, path: str,
                 children: dict[Any, Node] | list[Node] | None = None,
                 key_lines: dict[Any, int] | None = None) -> None:
        self.value, self.file, self.line, self.path = value, file, line, path
        self._children = children
        self._key_lines = key_lines or {}  # where each key of a mapping was written

    # errors ------------------------------------------------------------------------------
    def error(self, message: str, field: str | None = None) -> ConfigError:
        return ConfigError(message, file=self.file, line=self.line,
                           field=self.path if field is None else field)

    # navigation --------------------------------------------------------------------------
    def is_map(self) -> bool:
        return isinstance(self._children, dict)

    def is_list(self) -> bool:
        return isinstance(self._children, list)

    def _map(self) -> dict[Any, Node]:
        if not isinstance(self._children, dict):
            raise self.error(f"expected a mapping, got {kind_of(self.value)}")
        return self._children

    def _child_path(self, key: Any) -> str:
        return f"{self.path}.{key}" if self.path else str(key)

    def __contains__(self, key: object) -> bool:
        return isinstance(self._children, dict) and key in self._children

    def child(self, key: Any) -> Node | None:
        """The child at ``key`` (a mapping key or a list index), or None."""
        if isinstance(self._children, dict):
            return self._children.get(key)
        if isinstance(self._children, list) and isinstance(key, int) \
                and 0 <= key < len(self._children):
            return self._children[key]
        return None

    def subset(self, keys: Collection[Any]) -> Node:
        """This mapping with only ``keys`` (those present), keeping files and lines."""
        children = {k: c for k, c in self._map().items() if k in keys}
        return Node({k: c.value for k, c in children.items()}, file=self.file, line=self.line,
                    path=self.path, children=children,
                    key_lines={k: v for k, v in self._key_lines.items() if k in children})

    def find(self, path: str) -> Node | None:
        """The node at a dotted ``path`` below this one (``bus.links.R1->R2.delay_s``,
        ``items[0]``), or None; keys may themselves contain dots."""
        if not path:
            return self
        if isinstance(self._children, dict):
            for key in sorted(self._children, key=lambda k: -len(str(k))):
                k = str(key)
                if path == k or path.startswith(k + ".") or path.startswith(k + "["):
                    found = self._children[key].find(path[len(k):].lstrip("."))
                    if found is not None:
                        return found
        if isinstance(self._children, list) and path.startswith("["):
            index, _, rest = path[1:].partition("]")
            if index.isdigit() and int(index) < len(self._children):
                return self._children[int(index)].find(rest.lstrip("."))
        return None

    def place(self, exc: ConfigError) -> ConfigError:
        """``exc`` (an error naming only its field) with the file and line of that field here."""
        if exc.line is not None or not exc.field:
            return exc
        node = self.find(exc.field)
        return ConfigError(exc.message, file=self.file,
                           line=node.line if node is not None else None, field=exc.field)

    def key_line(self, key: Any, default: int) -> int:
        """The line where ``key`` of this mapping was written."""
        return self._key_lines.get(key, default)

    def __getitem__(self, key: str) -> Node:
        children = self._map()
        if key not in children:
            raise self.error("missing required field", field=self._child_path(key))
        return children[key]

    def get(self, key: str, default: Any = _MISSING) -> Node | None:
        children = self._map()
        if key in children:
            return children[key]
        if default is _MISSING:
            return None
        return Node(default, file=self.file, line=self.line, path=self._child_path(key),
                    children=_wrap_children(default, self.file, self.line,
                                            self._child_path(key)))

    def keys(self) -> list[Any]:
        return list(self._map())

    def items(self) -> Iterator[tuple[Any, Node]]:
        return iter(self._map().items())

    def __iter__(self) -> Iterator[Node]:
        if not isinstance(self._children, list):
            raise self.error(f"expected a list, got {kind_of(self.value)}")
        return iter(self._children)

    def __bool__(self) -> bool:
        return True  # a present node is truthy whatever its value (``if node:`` means present)

    def __len__(self) -> int:
        return len(self._children) if self._children is not None else 0

    def check_keys(self, allowed: Collection[str], required: Collection[str] = ()) -> None:
        """Reject keys outside ``allowed`` (naming the nearest valid one) and missing ones."""
        children = self._map()
        allowed_set = set(allowed)
        for key, child in children.items():
            if key not in allowed_set:
                hint = _nearest(str(key), allowed_set)
                msg = "unknown key" + (f" (did you mean '{hint}'?)" if hint else "")
                raise ConfigError(msg, file=self.file, line=self._key_lines.get(key, child.line),
                                  field=self._child_path(key))
        for key in required:
            if key not in children:
                raise self.error("missing required field", field=self._child_path(key))

    # typed reads -------------------------------------------------------------------------
    def as_str(self, choices: Collection[str] | None = None) -> str:
        if not isinstance(self.value, str):
            raise self.error(f"expected a string, got {kind_of(self.value)}")
        if choices is not None and self.value not in choices:
            raise self.error(f"'{_one_line(self.value)}' is not one of "
                             f"{', '.join(sorted(choices))}")
        return self.value

    def as_bool(self) -> bool:
        if not isinstance(self.value, bool):
            raise self.error(f"expected true or false, got {kind_of(self.value)}")
        return self.value

    def as_float(self, *, min: float | None = None, max: float | None = None,
                 positive: bool = False) -> float:
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(f"expected a number, got {kind_of(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error("expected a finite number")
        if positive and v <= 0:
            raise self.error(f"must be > 0, got {v:g}")
        if min is not None and v < min:
            raise self.error(f"must be >= {min:g}, got {v:g}")
        if max is not None and v > max:
            raise self.error(f"must be <= {max:g}, got {v:g}")
        return v

    def as_int(self, *, min: int | None = None, max: int | None = None) -> int:
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(f"expected an integer, got {kind_of(v)}")
        if min is not None and v < min:
            raise self.error(f"must be >= {min}, got {v}")
        if max is not None and v > max:
            raise self.error(f"must be <= {max}, got {v}")
        return v

    def as_floats(self, length: int | None = None) -> list[float]:
        """A list of numbers, optionally of a fixed length."""
        items = list(self)
        if length is not None and len(items) != length:
            raise self.error(f"expected {length} numbers, got {len(items)}")
        return [item.as_float() for item in items]

    def as_list(self) -> list[Node]:
        return list(self)

    def plain(self) -> Any:
        """The plain Python value (dicts, lists, scalars)."""
        return self.value


def kind_of(value: Any) -> str:
    """How a value reads in an error message: 'a string ('x')', 'a list', …."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({value})"
    if isinstance(value, int | float):
        return f"a number ({value})"
    if isinstance(value, str):
        return f"a string ('{_one_line(value)}')"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def _one_line(text: str) -> str:
    """``text`` as it may appear in a one-line message (control characters escaped)."""
    return text if text.isprintable() else repr(text)[1:-1]


def _nearest(word: str, options: set[str]) -> str | None:
    import difflib

    close = difflib.get_close_matches(word, sorted(options), n=1, cutoff=0.6)
    return close[0] if close else None


def _wrap_children(value: Any, file: str, line: int, path: str) -> dict[Any, Node] | \
        list[Node] | None:
    if isinstance(value, dict):
        return {k: Node(v, file=file, line=line, path=f"{path}.{k}" if path else str(k),
                        children=_wrap_children(v, file, line, f"{path}.{k}" if path else str(k)))
                for k, v in value.items()}
    if isinstance(value, list):
        return [Node(v, file=file, line=line, path=f"{path}[{i}]",
                     children=_wrap_children(v, file, line, f"{path}[{i}]"))
                for i, v in enumerate(value)]
    return None


_PLAIN_TAGS = ("tag:yaml.org,2002:map", "tag:yaml.org,2002:seq")
_SCALAR_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null",
                                                     "timestamp")}


class _Loader(yaml.SafeLoader):
    def __init__(self, text: str, file: str) -> None:
        super().__init__(text)
        self.hil_file = file
        self.built = 0  # nodes built, aliases expanded
        self.unique: set[int] = set()  # nodes written
        self.merged = 0  # pairs added by merge keys

    def flatten_mapping(self, node: yaml.MappingNode) -> None:
        before = len(node.value)
        super().flatten_mapping(node)  # recursive through this override
        self.merged += max(0, len(node.value) - before)
        if self.merged > MAX_ALIAS_NODES:
            raise ConfigError(f"YAML merge keys expand to more than {MAX_ALIAS_NODES} entries",
                              file=self.hil_file, line=node.start_mark.line + 1)


def _count(node: yaml.Node, loader: _Loader, file: str, ancestors: set[int]) -> int:
    line = node.start_mark.line + 1
    if id(node) in ancestors:
        raise ConfigError("a YAML alias refers to a node that contains it", file=file,
                          line=line)
    if len(ancestors) >= MAX_DEPTH:
        raise ConfigError(f"nested deeper than {MAX_DEPTH} levels", file=file, line=line)
    loader.built += 1
    loader.unique.add(id(node))
    if loader.built - len(loader.unique) > MAX_ALIAS_NODES:
        raise ConfigError(f"YAML aliases expand to more than {MAX_ALIAS_NODES} nodes",
                          file=file, line=line)
    return line


def _scalar(node: yaml.Node, loader: _Loader, file: str, path: str) -> Any:
    line = node.start_mark.line + 1
    if not isinstance(node, yaml.ScalarNode) or node.tag not in _SCALAR_TAGS:
        raise ConfigError(f"tag {node.tag} is not allowed: plain data only", file=file,
                          line=line, field=path)
    try:
        return loader.construct_object(node, deep=True)
    except (ValueError, OverflowError, TypeError) as exc:
        raise ConfigError(f"cannot read {node.value[:40]!r}: {str(exc)[:80]}", file=file,
                          line=line, field=path) from None


def _build(node: yaml.Node, loader: _Loader, file: str, path: str,
           ancestors: set[int] | None = None) -> Node:
    ancestors = set() if ancestors is None else ancestors
    line = _count(node, loader, file, ancestors)
    if isinstance(node, yaml.MappingNode | yaml.SequenceNode) and node.tag not in _PLAIN_TAGS:
        raise ConfigError(f"tag {node.tag} is not allowed: plain data only", file=file,
                          line=line, field=path)
    if isinstance(node, yaml.MappingNode):
        loader.flatten_mapping(node)
        ancestors.add(id(node))
        children: dict[Any, Node] = {}
        key_lines: dict[Any, int] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise ConfigError("mapping keys must be plain strings or numbers",
                                  file=file, line=key_node.start_mark.line + 1, field=path)
            key = _scalar(key_node, loader, file, path)
            if not isinstance(key, str | int | float):
                raise ConfigError("mapping keys must be plain strings or numbers",
                                  file=file, line=key_node.start_mark.line + 1, field=path)
            if isinstance(key, str) and not key.isprintable():
                raise ConfigError(f"mapping key '{_one_line(key)}' is not one line of "
                                  "printable text", file=file,
                                  line=key_node.start_mark.line + 1, field=path)
            if key in children:
                raise ConfigError("duplicate key", file=file, line=key_node.start_mark.line + 1,
                                  field=f"{path}.{key}" if path else str(key))
            child_path = f"{path}.{key}" if path else str(key)
            children[key] = _build(value_node, loader, file, child_path, ancestors)
            key_lines[key] = key_node.start_mark.line + 1
        ancestors.discard(id(node))
        return Node({k: c.value for k, c in children.items()}, file=file, line=line, path=path,
                    children=children, key_lines=key_lines)
    if isinstance(node, yaml.SequenceNode):
        ancestors.add(id(node))
        items = [_build(n, loader, file, f"{path}[{i}]", ancestors)
                 for i, n in enumerate(node.value)]
        ancestors.discard(id(node))
        return Node([c.value for c in items], file=file, line=line, path=path, children=items)
    return Node(_scalar(node, loader, file, path), file=file, line=line, path=path)


def _too_big(size: int, file: str) -> ConfigError:
    return ConfigError(f"the file is {size} bytes; files above {MAX_FILE_BYTES} bytes "
                       f"({MAX_FILE_BYTES >> 20} MiB) are refused", file=file)


def load_text(text: str, file: str = "<string>") -> Node:
    """Parse YAML text into a ``Node`` tree; syntax errors become one-line ``ConfigError``s."""
    size = len(text.encode("utf-8", errors="surrogatepass"))
    if size > MAX_FILE_BYTES:
        raise _too_big(size, file)
    loader: _Loader | None = None
    try:
        loader = _Loader(text, file)  # the reader checks characters here already
        root = loader.get_single_node()
        if root is None:
            raise ConfigError("the file is empty", file=file, line=1)
        return _build(root, loader, file, "")
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        line = mark.line + 1 if mark is not None else None
        raise ConfigError(f"YAML syntax: {exc.problem}", file=file, line=line) from None
    except yaml.YAMLError as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"YAML: {first}", file=file) from None
    except RecursionError:
        raise ConfigError(f"nested deeper than {MAX_DEPTH} levels", file=file) from None
    finally:
        if loader is not None:
            loader.dispose()


def load_file(path: str | Path) -> Node:
    p = Path(path)
    try:
        with p.open("rb") as fh:  # bounded: a FIFO or /dev/zero has no size to trust
            data = fh.read(MAX_FILE_BYTES + 1)
        if len(data) > MAX_FILE_BYTES:
            raise _too_big(max(len(data), p.stat().st_size), str(p))
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise ConfigError("no such file", file=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read: {exc}", file=str(p)) from None
    return load_text(text, str(p))
