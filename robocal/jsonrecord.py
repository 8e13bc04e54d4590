"""Typed JSON records: frozen dataclasses read from plain JSON with one-line messages, written back unchanged.

A record is a frozen, keyword-only dataclass deriving from :class:`Record`; its field annotations are the JSON
types: ``float`` (a finite number; ``finite=False`` also takes inf/NaN), ``int``, ``bool``, ``str``, ``X | None``
(null allowed), ``tuple[T, ...]`` (a list), ``tuple[T, T, T]`` (a list of that length), ``Mapping[str, T]`` (an
object), another record (an object) or ``Any`` (any JSON value, kept as read, frozen). :func:`key` sets a field's
JSON name and what happens when the key is absent:

- ``required`` (the default): absent is an error;
- ``default``: absent gives the default, and the key is always written (keys that older files lack);
- ``omit``: absent gives None, and None is not written (keys the producer writes only sometimes).

Keys a record does not declare are kept in ``other_keys`` and written back after the declared ones, so
``to_json(from_json(d)) == d`` for every ``d`` whose declared keys are present, including files of a newer
version with keys this one does not know. Lists come back as tuples and objects as :class:`FrozenDict`.

Messages (:class:`RecordError`, a ValueError) name the file (``where``) and the key path: ``'key'`` for a
top-level key, ``a.b[2].c`` below it — ``r.json: missing key 'planes'``, ``r.json: drift missing key
'order_span'``, ``r.json: anchors[0].cable_offset_mm must be a finite number, got '1'``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar, Self

import numpy as np

ABSENT = ("required", "default", "omit")


class RecordError(ValueError):
    """A JSON value that does not fit its record; the message is one line naming the file and the key path."""


def shown(v: Any) -> str:
    """A JSON value as a message quotes it: null, true, an object, a list of 3, 'text' (40 characters), 2.5."""
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, Mapping):
        return "an object"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    if isinstance(v, str):
        return repr(v[:40])
    return repr(v)


class FrozenDict(Mapping[str, Any]):
    """A read-only dict (JSON objects inside records); equal to any mapping with the same items."""

    __slots__ = ("_d",)

    def __init__(self, items: Mapping[str, Any] | None = None) -> None:
        self._d: dict[str, Any] = dict(items or {})

    def __getitem__(self, k: str) -> Any:
        return self._d[k]

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __repr__(self) -> str:
        return f"FrozenDict({self._d!r})"

    def __getstate__(self) -> dict[str, Any]:
        return self._d

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._d = state


def freeze(v: Any) -> Any:
    """A JSON value with its lists as tuples and its objects as :class:`FrozenDict` (deep)."""
    if isinstance(v, Mapping):
        return FrozenDict({str(k): freeze(x) for k, x in v.items()})
    if isinstance(v, (list, tuple)):
        return tuple(freeze(x) for x in v)
    return v


def thaw(v: Any) -> Any:
    """The plain JSON value of a frozen one (records written with their ``to_json``)."""
    if isinstance(v, Record):
        return v.to_json()
    if isinstance(v, Mapping):
        return {k: thaw(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return [thaw(x) for x in v]
    return v


def key(name: str | None = None, *, absent: str = "required", default: Any = None, what: str | None = None,
        length: int | None = None, min_length: int = 0, finite: bool = True, label: bool = False,
        between: tuple[int, int] | None = None) -> Any:
    """A record field: JSON ``name`` (default: the attribute's), the ``absent`` policy (see the module), the
    ``what`` a message says the value must be, list ``length``/``min_length``, ``finite=False`` for numbers that
    may be inf/NaN, ``label=True`` for text labels that may be written as integers, integer range ``between``."""
    if absent not in ABSENT:
        raise ValueError(f"absent must be one of {', '.join(ABSENT)}, got {absent!r}")
    md = {"key": name, "absent": absent, "what": what, "length": length, "min_length": min_length, "finite": finite,
          "label": label, "between": between}
    if absent == "required":
        return dataclasses.field(metadata=md)
    if isinstance(default, Mapping):
        frozen = freeze(default)
        return dataclasses.field(default_factory=lambda: frozen, metadata=md)
    return dataclasses.field(default=default, metadata=md)


class KeyPath:
    """Where a value sits: the file and the key path below the root."""

    __slots__ = ("where", "parts")

    def __init__(self, where: str, parts: tuple[str | int, ...] = ()) -> None:
        self.where = where
        self.parts = parts

    def __truediv__(self, part: str | int) -> KeyPath:
        return KeyPath(self.where, self.parts + (part,))

    def text(self) -> str:
        """``'key'`` at the top level, ``a.b[2].c`` below it."""
        if len(self.parts) == 1 and isinstance(self.parts[0], str):
            return f"'{self.parts[0]}'"
        return self.plain()

    def plain(self) -> str:
        """``a.b[2].c`` (unquoted at every level)."""
        out = ""
        for p in self.parts:
            out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
        return out

    def error(self, text: str) -> RecordError:
        """``<where>: <path> <text>`` (``<where>: <text>`` at the root)."""
        return RecordError(f"{self.where}: {self.text()} {text}" if self.parts else f"{self.where}: {text}")

    def must(self, what: str, got: Any) -> RecordError:
        return self.error(f"must be {what}, got {shown(got)}")

    def missing(self, name: str, hint: str = "") -> RecordError:
        if not self.parts:
            return RecordError(f"{self.where}: missing key '{name}'{hint}")
        return RecordError(f"{self.where}: {self.plain()} missing key '{name}'")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Record:
    """Base of the typed records (see the module). ``other_keys``: the keys the record does not declare, as read."""

    other_keys: Mapping[str, Any] = dataclasses.field(default_factory=FrozenDict, repr=False)

    # the text after "missing key 'k'" at the root (what the file probably is not)
    missing_hint: ClassVar[str] = ""
    # the message when the root is not an object: "expected <this>, got ..."
    root_what: ClassVar[str] = "a JSON object"

    @classmethod
    def from_json(cls, obj: Any, where: str = "JSON") -> Self:
        """Validate and read ``obj`` (a parsed JSON object); RecordError naming ``where`` and the key path."""
        root = KeyPath(where)
        if not isinstance(obj, Mapping):
            raise RecordError(f"{where}: expected {cls.root_what}, got {shown(obj)}")
        out: Self = _record(cls, obj, root)
        return out

    def to_json(self) -> dict[str, Any]:
        """The plain JSON object (declared keys in declaration order, then the other keys as read)."""
        out: dict[str, Any] = {}
        for f in _fields(type(self)):
            v = getattr(self, f.name)
            if v is None and f.metadata.get("absent") == "omit":
                continue
            out[f.metadata.get("key") or f.name] = thaw(v)
        for k, v in self.other_keys.items():
            out[k] = thaw(v)
        return out

    def check(self, at: KeyPath) -> None:
        """Checks across fields after reading (raise ``at.error(...)``); none by default."""


# --------------------------------------------------------------------------------------------------- reading
_HINTS: dict[type, dict[str, Any]] = {}


def _fields(cls: type) -> tuple[dataclasses.Field[Any], ...]:
    return tuple(f for f in dataclasses.fields(cls) if f.name != "other_keys")


def _hints(cls: type) -> dict[str, Any]:
    h = _HINTS.get(cls)
    if h is None:
        h = _HINTS[cls] = typing.get_type_hints(cls)
    return h


def _record(cls: type[Any], obj: Any, at: KeyPath) -> Any:
    if not isinstance(obj, Mapping):
        raise at.must("an object", obj)
    hints = _hints(cls)
    values: dict[str, Any] = {}
    declared: set[str] = set()
    for f in _fields(cls):
        md = f.metadata
        name = md.get("key") or f.name
        declared.add(name)
        if name not in obj:
            if md.get("absent", "required") == "required":
                raise at.missing(name, cls.missing_hint)
            continue
        values[f.name] = _value(hints[f.name], obj[name], at / name, md)
    other = FrozenDict({str(k): freeze(v) for k, v in obj.items() if k not in declared})
    rec = cls(other_keys=other, **values)
    rec.check(at)
    return rec


def _describe(tp: Any, md: Mapping[str, Any]) -> str:
    """What a value of type ``tp`` must be, for messages."""
    if md.get("what"):
        return str(md["what"])
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _describe(inner[0], {**md, "what": None}) if len(inner) == 1 else "a JSON value"
    if tp is float:
        return "a finite number" if md.get("finite", True) else "a number"
    if tp is int:
        b = md.get("between")
        return f"an integer {b[0]}..{b[1]}" if b else "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a text label" if md.get("label") else "a string"
    if origin is tuple:
        n = md.get("length") or (len(args) if args and args[-1] is not Ellipsis else None)
        elem = _plural(args[0])
        return f"a list of {n} {elem}" if n else ("a non-empty list of " if md.get("min_length") else "a list of ") + elem
    return "an object"


def _plural(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _plural(inner[0]) if len(inner) == 1 else "values"
    if tp is float:
        return "finite numbers"
    if tp is int:
        return "integers"
    if tp is str:
        return "strings"
    if origin is tuple:
        return "lists"
    return "objects"


def _number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _value(tp: Any, v: Any, at: KeyPath, md: Mapping[str, Any]) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"record field {at.text()}: only X | None unions are supported, got {tp}")
        return _value(inner[0], v, at, {**md, "what": md.get("what")})
    if tp is Any:
        return freeze(v)
    if tp is float:
        if not _number(v) or (md.get("finite", True) and not math.isfinite(float(v))):
            raise at.must(_describe(tp, md), v)
        return float(v)
    if tp is int:
        if not isinstance(v, (int, np.integer)) or isinstance(v, (bool, np.bool_)):
            raise at.must(_describe(tp, md), v)
        b = md.get("between")
        if b and not b[0] <= int(v) <= b[1]:
            raise at.must(_describe(tp, md), v)
        return int(v)
    if tp is bool:
        if not isinstance(v, (bool, np.bool_)):
            raise at.must(_describe(tp, md), v)
        return bool(v)
    if tp is str:
        if isinstance(v, str):
            return v
        if md.get("label") and isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
            return str(v)
        raise at.must(_describe(tp, md), v)
    if origin is tuple:
        fixed = bool(args) and args[-1] is not Ellipsis
        n = md.get("length") or (len(args) if fixed else None)
        if not isinstance(v, (list, tuple)) or (n is not None and len(v) != n) or len(v) < md.get("min_length", 0):
            raise at.must(_describe(tp, md), v)
        elem_md = {"finite": md.get("finite", True), "label": md.get("label", False)}
        return tuple(_value(args[i] if fixed else args[0], x, at / i, elem_md) for i, x in enumerate(v))
    if origin is Mapping:
        if not isinstance(v, Mapping):
            raise at.must(md.get("what") or "an object", v)
        elem_md = {"finite": md.get("finite", True), "label": md.get("label", False)}
        return FrozenDict({str(k): _value(args[1], x, at / str(k), elem_md) for k, x in v.items()})
    if isinstance(tp, type) and issubclass(tp, Record):
        if not isinstance(v, Mapping):
            raise at.must(md.get("what") or "an object", v)
        return _record(tp, v, at)
    raise TypeError(f"record field {at.text()}: unsupported type {tp!r}")
