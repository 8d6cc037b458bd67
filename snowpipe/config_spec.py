"""The value specs that the shot.toml schema's fields carry (``snowpipe.config``): one per kind
of key. ``coerce`` returns the canonical Python value or raises :class:`Invalid` with the
allowed-values text, which the config loader puts into its one-line error.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from typing import Any


class Invalid(Exception):
    """A value failed its spec; the argument says what is allowed."""


def is_number(value: Any) -> bool:
    # bool is a subclass of int in Python, but `alpha = true` is a mistake, not 1.
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _fmt(number: float) -> str:
    if isinstance(number, int) and not isinstance(number, bool):
        return str(number)  # exact: 2**64 - 1 as a float would print 1.8446744073709552e+19
    return str(int(number)) if float(number).is_integer() and abs(number) < 1e15 else repr(float(number))


def toml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        # A JSON string with non-ASCII kept literally is a valid TOML basic string.
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, float):
        return repr(value)  # repr round-trips exactly; values are validated finite
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_scalar(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


@dataclass(frozen=True)
class Spec:
    unit: str = ""

    def coerce(self, value: Any) -> Any:
        raise NotImplementedError

    def allowed(self) -> str:
        raise NotImplementedError

    def to_plain(self, value: Any) -> Any:
        """The TOML-native value (tuples become lists) for to_toml and hashing."""
        return list(value) if isinstance(value, tuple) else value


@dataclass(frozen=True)
class Number(Spec):
    integer: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def allowed(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        if self.lo is not None and self.hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            text = f"{kind} in {left}{_fmt(self.lo)}, {_fmt(self.hi)}{right}"
        elif self.lo is not None:
            text = f"{kind} {'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        elif self.hi is not None:
            text = f"{kind} {'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        else:
            text = kind
        return f"{text} ({self.unit})" if self.unit else text

    def coerce(self, value: Any) -> Any:
        if self.integer:
            if not is_int(value):
                raise Invalid(self.allowed())
            number = int(value)
        else:
            try:  # TOML integers are unbounded: float() of a 400-digit one overflows
                number = float(value) if is_number(value) else math.nan
            except OverflowError:
                number = math.nan
            if not math.isfinite(number):
                raise Invalid(self.allowed())
        too_low = self.lo is not None and (number <= self.lo if self.lo_open else number < self.lo)
        too_high = self.hi is not None and (number >= self.hi if self.hi_open else number > self.hi)
        if too_low or too_high:
            raise Invalid(self.allowed())
        return number


@dataclass(frozen=True)
class Text(Spec):
    pattern: str = ""  # full-match regex; "" accepts any string
    pattern_text: str = ""

    def allowed(self) -> str:
        return f"a string matching {self.pattern_text or self.pattern}" if self.pattern else "a string"

    def coerce(self, value: Any) -> Any:
        if not isinstance(value, str) or (self.pattern and not re.fullmatch(self.pattern, value)):
            raise Invalid(self.allowed())
        return value


@dataclass(frozen=True)
class Choice(Spec):
    options: tuple[str, ...] = ()

    def allowed(self) -> str:
        return "one of " + ", ".join(repr(o) for o in self.options)

    def coerce(self, value: Any) -> Any:
        if value not in self.options or not isinstance(value, str):
            raise Invalid(self.allowed())
        return value


@dataclass(frozen=True)
class Bool(Spec):
    def allowed(self) -> str:
        return "true or false"

    def coerce(self, value: Any) -> Any:
        if not isinstance(value, bool):
            raise Invalid(self.allowed())
        return value


@dataclass(frozen=True)
class Array(Spec):
    """A fixed-length array of numbers; optionally ordered, optionally given as one scalar."""

    length: int = 2
    item: Number = Number()
    ordered: bool = False  # item[0] <= item[1], e.g. an inclusive frame range
    scalar_ok: bool = False  # `resolution = 512` means [512, 512]

    def allowed(self) -> str:
        text = f"an array of {self.length} items, each {self.item.allowed()}"
        if self.ordered:
            text += ", first <= last"
        if self.scalar_ok:
            text = f"one integer or {text}"
        return text

    def coerce(self, value: Any) -> Any:
        if self.scalar_ok and is_number(value):
            value = [value] * self.length
        if not isinstance(value, list) or len(value) != self.length:
            raise Invalid(self.allowed())
        try:
            items = tuple(self.item.coerce(v) for v in value)
        except Invalid:
            raise Invalid(self.allowed()) from None
        if self.ordered and list(items) != sorted(items):
            raise Invalid(self.allowed())
        return items


REQUIRED = dataclasses.MISSING


def spec_field(spec: Spec, default: Any = REQUIRED) -> Any:
    """A dataclass field whose metadata holds its spec: the schema lives on the dataclass."""
    return dataclasses.field(default=default, metadata={"spec": spec})


def field_spec(section: type, name: str) -> Any:
    """The spec of ``section``'s field ``name`` (its bounds, for a message that quotes them)."""
    return next(f for f in dataclasses.fields(section) if f.name == name).metadata["spec"]


def real(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
         hi_open: bool = False, unit: str = "") -> Number:
    return Number(unit=unit, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)


def integer(lo: int | None = None, hi: int | None = None, unit: str = "") -> Number:
    return Number(unit=unit, integer=True, lo=lo, hi=hi)
