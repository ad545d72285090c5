"""The units of what points measure, through pint: which units fit a kind of measure (checked
when a site loads), how people write them (°C, µA, MPa: what reports and terminals show), and a
reading's value in the point's unit (a robot that reports °F for a point the site measures in
°C is converted before grading; an offset scale converts as one: 212 °F is 100 °C).

What fits a kind (``fits``):

==============  ==================================================================================
temperature     an absolute temperature: degC (°C, ℃), K, degF (°F), degR; pint converts it to
                kelvin. A temperature difference (``delta_degC``) is no reading of a temperature
pressure        a pressure: bar, mbar, Pa, kPa, MPa, psi, atm, inHg, ...
current         a current: A, mA, uA (µA), kA
level           a length (mm, cm, m, in) or a share of full: % or ‰
count           the word ``count``: a tally (operations of a breaker, surge arrester strikes)
position        the word ``state``: a position word (open, closed, ...) has no physical unit
==============  ==================================================================================

``count`` and ``state`` are words, not physical units (pint would take ``count`` for a
dimensionless unit and know no ``state``): they are matched as words and never converted.
A unit is a ``ValueError`` here when it cannot be used, saying why; callers add the file, point
and key. The registry is made once, on first use (about 0.2 s).
"""

from __future__ import annotations

import functools
import math
import threading

WORDS = {"count": "count", "position": "state"}  # kinds whose unit is a word, not a physical unit
MAX_UNIT = 40  # characters of a unit: more is no unit (a robot's report is bounded text)
# what each physical kind's unit must convert to (pint's dimensionality), and a reference unit
_FITS = {"temperature": ("kelvin",), "pressure": ("pascal",), "current": ("ampere",), "level": ("meter", "percent")}
_SHARES = ("percent", "permille")  # the dimensionless units a level may be read in (not radians, not ppm)
_SAY = {"temperature": "an absolute temperature (degC, K, degF)", "pressure": "a pressure (bar, kPa, MPa, psi)",
        "current": "a current (A, mA, uA)", "level": "a length (mm, m) or a share of full (%)"}
SIGNIFICANT = 12  # digits a converted value keeps: the float noise of the conversion goes (212 degF is 100 degC, not 100.00000000000006)

_lock = threading.Lock()
_made: list = []  # the registry, once made


def _registry():
    if not _made:
        with _lock:  # (the service grades on several threads: one registry)
            if not _made:
                import pint

                # ℃ and ℉, single characters some keyboards and instruments give, as pint's symbols
                _made.append(pint.UnitRegistry(preprocessors=[lambda s: s.replace("℃", "degC").replace("℉", "degF")]))
    return _made[0]


@functools.lru_cache(maxsize=512)
def _unit(text: str):
    """pint's Unit for ``text``; ValueError saying why there is none."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("an empty unit is no unit")
    if len(text) > MAX_UNIT:
        raise ValueError(f"a unit of {len(text)} characters is no unit")
    try:
        return _registry().parse_units(text)
    except Exception:  # (pint raises a dozen kinds, from its tokenizer to its definitions, on text nobody knows)
        raise ValueError(f"unit {text[:MAX_UNIT]!r} is not a unit pint knows") from None


def fits(kind: str, unit: str) -> None:
    """Refuse (ValueError, saying why) a ``unit`` that is no unit, or none for a ``kind`` of
    measure (the table in the module docstring)."""
    if kind in WORDS:
        if unit != WORDS[kind]:
            raise ValueError(f"unit {unit!r}: a {kind} has the unit {WORDS[kind]!r} (it is not a physical quantity)")
        return
    u = _unit(unit)
    reg = _registry()
    if not any(u.is_compatible_with(ref) for ref in _FITS[kind]):
        raise ValueError(f"unit {unit!r} is {_what(u)}, not {_SAY[kind]}")
    if kind == "level" and u.dimensionless and not any(u == reg.parse_units(s) for s in _SHARES):
        raise ValueError(f"unit {unit!r} is no share of full: a level is {_SAY[kind]}")
    if kind == "temperature":
        try:
            reg.Quantity(0.0, u).to("degree_Celsius")
        except Exception:  # (a difference of temperatures, delta_degC, has no zero on a scale)
            raise ValueError(f"unit {unit!r} is a temperature difference, not {_SAY[kind]}") from None


# what a unit measures, said to a person ('[mass] / [length] / [time] ** 2' says little)
_NAMED = (("kelvin", "a temperature"), ("pascal", "a pressure"), ("ampere", "a current"), ("meter", "a length"),
          ("volt", "a voltage"), ("coulomb", "a charge"), ("farad", "a capacitance"), ("second", "a time"), ("gram", "a mass"))


def _what(u) -> str:
    s = _shown_unit(u)
    for ref, name in _NAMED:
        if u.is_compatible_with(ref):
            return f"{name} ({s})"
    return f"a share ({s})" if u.dimensionless else f"of dimension {u.dimensionality} ({s})"


def _shown_unit(u) -> str:
    return format(u, "~P")


@functools.lru_cache(maxsize=512)
def shown(unit) -> str:
    """A unit as people write it: °C for degC, µA for uA, % for percent, MPa, kV; a word
    (count, state) as it is; text that is no unit as it is (the caller escapes it for a
    terminal); none as ''."""
    if not unit:
        return ""
    if unit in WORDS.values():
        return unit
    try:
        return _shown_unit(_unit(unit))
    except ValueError:
        return str(unit)


def same(a: str, b: str) -> bool:
    """Do two spellings name one unit (degC and °C do; degC and K do not)?"""
    if a == b:
        return True
    try:
        return _unit(a) == _unit(b)
    except ValueError:
        return False


def convert(value: float, unit: str, to: str) -> float:
    """``value`` in ``unit`` as a value in ``to`` (offset scales as well: degF to degC), to
    ``SIGNIFICANT`` digits; ValueError when ``unit`` is no unit or does not convert to ``to``."""
    if same(unit, to):
        return value
    if unit in WORDS.values() or to in WORDS.values():
        raise ValueError(f"unit {unit[:MAX_UNIT]!r} is not {shown(to)}")
    src, dst = _unit(unit), _unit(to)
    reg = _registry()
    try:
        out = float(reg.Quantity(float(value), src).to(dst).magnitude)
        zero = float(reg.Quantity(0.0, src).to(dst).magnitude)  # (an offset scale's zero: 0 degF is -17.8 degC)
    except Exception:  # (a DimensionalityError: it measures something else)
        raise ValueError(f"unit {unit[:MAX_UNIT]!r} is {_what(src)}, the point measures {shown(to)}") from None
    return _rounded(out, max(abs(out), abs(zero)))


def _rounded(x: float, scale: float) -> float:
    """``x`` to ``SIGNIFICANT`` digits of ``scale``: the value's own, or an offset's (32 degF
    goes through 273.15 K: its 0 degC comes back as 5.7e-14, noise of the offset's digits)."""
    if not (math.isfinite(x) and scale > 0 and math.isfinite(scale)):
        return x
    return round(x, SIGNIFICANT - 1 - math.floor(math.log10(scale))) + 0.0  # (+ 0.0: no -0.0)


@functools.lru_cache(maxsize=64)
def kelvin_step(unit: str) -> float:
    """How many kelvin one degree of temperature ``unit`` is: 1 for degC and K, 5/9 for degF
    (the standards' differences, NETA ΔT and DL/T 664's rise, are in kelvin)."""
    reg = _registry()
    u = _unit(unit)
    step = float(reg.Quantity(1.0, u).to("kelvin").magnitude - reg.Quantity(0.0, u).to("kelvin").magnitude)
    return _rounded(step, step)
