"""The checks a scene's values are held to: one per kind of value, each saying what it expects.

A check is a callable that returns the value in its canonical form (a float, a tuple, ...) or
raises ``Bad`` with what would fit (``expected``); its ``desc`` is the same sentence, which the
scene file reference (docs/scenes.md) prints. The scene model (``model.py``) names the check of
every field, and scene files, ``render()`` overrides and ``Scene`` objects built in Python are
all held to it (``validate.py``, ``config.py``).

The bounds and why (docs/stability.md): numbers beyond ``MAX_MAGNITUDE`` overflow float32
arithmetic (1e15² is still finite in float32, 1e300 is inf, and inf · 0 is NaN); below
``MIN_LENGTH`` a direction's squared length underflows to 0; the lens bounds ``MIN_FOV_Y`` and
``MAX_FAR_NEAR`` keep the inverse of W·V·P, through which the water plane reaches clip space,
finite and non-singular in float64 (docs/stability.md, "Cameras").
"""

from __future__ import annotations

import math

import numpy as np

MAX_MAGNITUDE = 1e15
MIN_LENGTH = 1e-15
MIN_FOV_Y = 1e-6  # radians
MAX_FAR_NEAR = 1e10
MAX_SIDE = 8192  # pixels per side of a target or an image
MAX_WATER_GRID = 2049  # water grid vertices per axis, as for heightmaps


class Bad(Exception):
    """A value does not fit its key: ``expected`` says what would."""

    def __init__(self, expected: str):
        super().__init__(expected)
        self.expected = expected


class TooBig(Bad):
    """A finite number beyond ``MAX_MAGNITUDE``."""


class WrongKind(Bad):
    """An object of the wrong kind where Python code passes one (a TypeError there)."""


def show_value(value, limit: int = 60) -> str:
    """``repr(value)`` escaped and cut to ``limit`` characters, for one-line error messages."""
    try:
        text = repr(value)
    except ValueError:  # an int past Python's digit limit for str()
        text = f"<an integer of {value.bit_length()} bits>"
    text = text.encode("ascii", "backslashreplace").decode("ascii")
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def described(desc: str):
    def attach(check):
        check.desc = desc
        return check

    return attach


def is_number(v) -> bool:
    """A real number: Python's or NumPy's int or float, not a bool."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def is_integer(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def number(lo=None, hi=None, lo_open=False, hi_open=False):
    """A finite real number of magnitude at most ``MAX_MAGNITUDE``, optionally within bounds."""
    if lo is not None and hi is not None:
        desc = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        desc = f"a number {'>' if lo_open else '>='} {lo:g}"
    else:
        desc = "a finite number"

    @described(desc)
    def check(v):
        if not is_number(v):
            raise Bad(desc)
        if is_integer(v) and abs(int(v)) > MAX_MAGNITUDE:  # before float(): 10**400 overflows it
            raise TooBig(f"{desc} of magnitude at most {MAX_MAGNITUDE:g}")
        v = float(v)
        if not math.isfinite(v):
            raise Bad(desc)
        if abs(v) > MAX_MAGNITUDE:
            raise TooBig(f"{desc} of magnitude at most {MAX_MAGNITUDE:g}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise Bad(desc)
        if hi is not None and (v > hi or (hi_open and v == hi)):
            raise Bad(desc)
        return v

    return check


def vector(n: int, elem=None, nonzero=False):
    """``n`` numbers (a TOML list, a Python tuple or list), each held to ``elem``."""
    elem = elem or number()
    desc = f"a list of {n} numbers" + ("" if elem.desc == "a finite number" else f", each {elem.desc}")
    desc += ", not all zero" if nonzero else ""

    @described(desc)
    def check(v):
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise Bad(desc)
        try:
            out = tuple(elem(x) for x in v)
        except TooBig:
            raise TooBig(f"{desc}, each of magnitude at most {MAX_MAGNITUDE:g}") from None
        except Bad:
            raise Bad(desc) from None
        if nonzero and not any(out):
            raise Bad(desc)
        if nonzero and max(abs(x) for x in out) < MIN_LENGTH:
            raise Bad(f"{desc}, of length at least {MIN_LENGTH:g}")
        return out

    return check


@described("a number >= 0 or a list of 3 numbers >= 0 (a number: grey)")
def color(v):
    elem = number(0.0)
    try:
        return (elem(v),) * 3 if not isinstance(v, (list, tuple)) else vector(3, elem)(v)
    except Bad as e:
        raise Bad(color.desc + (f", of magnitude at most {MAX_MAGNITUDE:g}" if isinstance(e, TooBig) else "")) from None


def int_pair(lo: int, hi: int):
    desc = f"a list of 2 integers in {lo}..{hi}"

    @described(desc)
    def check(v):
        if not isinstance(v, (list, tuple)) or len(v) != 2 or not all(is_integer(x) and lo <= x <= hi for x in v):
            raise Bad(desc)
        return (int(v[0]), int(v[1]))

    return check


def choice(*options):
    desc = "one of " + ", ".join(repr(o) for o in options)

    @described(desc)
    def check(v):
        if isinstance(v, np.generic) and not isinstance(v, np.bool_):
            v = v.item()  # np.int64(2) is the integer 2
        if isinstance(v, bool) or type(v) not in {type(o) for o in options} or v not in options:
            raise Bad(desc)
        return v

    check.options = options
    return check


@described("true or false")
def boolean(v):
    if not isinstance(v, bool):
        raise Bad(boolean.desc)
    return v


@described("a file path (a non-empty string)")
def path(v):
    if not isinstance(v, str) or not v:
        raise Bad(path.desc)
    return v


def instance(cls, what: str, optional: bool = False):
    """An object of ``cls`` (``what`` names it), or None when ``optional``."""
    desc = what + (" or None" if optional else "")

    @described(desc)
    def check(v):
        if v is None and optional:
            return None
        if not isinstance(v, cls):
            raise WrongKind(desc)
        return v

    return check


def address_mode(modes):
    """A texture address mode of ``modes`` for both axes, or a pair ``[u, v]`` of them (a
    ``texture.Sampler``'s ``address``): the mode, or the pair as a tuple."""
    names = ", ".join(repr(m) for m in modes)
    desc = f"one of {names}, or a list of 2 of them (u, v)"

    @described(desc)
    def check(v):
        if isinstance(v, str) and v in modes:
            return v
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(m, str) and m in modes for m in v):
            return (v[0], v[1])
        raise Bad(desc)

    return check


def optional(check):
    @described(f"{check.desc}, or None")
    def maybe(v):
        return None if v is None else check(v)

    return maybe


size = int_pair(1, MAX_SIDE)
finite, non_negative, unit = number(), number(0.0), number(0.0, 1.0)
positive = number(0.0, lo_open=True)
