"""The 64-bit unit of OpenIGTLink's SENSOR message (the specification's ``igtl_unit.h`` / ``igtl_unit.c``).

Layout of the ``uint64`` (bit 63 first)::

    prefix (4 bits) | 6 x (unit (6 bits) | exponent (4 bits, two's complement, -7..7))

The prefix (``IGTL_UNIT_PREFIX_*``: 0 none, 1 deka ... 7 peta, 9 deci ... 15 femto; 8 is unused) scales the
whole unit; each of the six slots holds an SI base unit (1 m, 2 g, 3 s, 4 A, 5 K, 6 mol, 7 cd) or an SI derived
unit (8 rad, 9 sr, 10 Hz, 11 N, ... 27 Sv) with its exponent, slot 0 in bits 50-59, slot 5 in bits 0-9. An
unused slot is unit 0 with exponent 0; the code 0 is "no unit". Here a unit is written as text the way SI writes
it, ``"N*m"``, ``"m/s^2"``, ``"mm"`` (the prefix on the first factor), and :meth:`Unit.parse` reads that back.
"""

from __future__ import annotations

import functools
import re
from collections import Counter
from dataclasses import dataclass

from trocar.errors import ValidationError
from trocar.io.igtl._errors import MalformedBodyError

#: ``IGTL_UNIT_PREFIX_*``: code -> (symbol, power of ten). Code 8 is not defined.
PREFIXES: dict[int, tuple[str, int]] = {
    0: ("", 0),
    1: ("da", 1),
    2: ("h", 2),
    3: ("k", 3),
    4: ("M", 6),
    5: ("G", 9),
    6: ("T", 12),
    7: ("P", 15),
    9: ("d", -1),
    10: ("c", -2),
    11: ("m", -3),
    12: ("u", -6),
    13: ("n", -9),
    14: ("p", -12),
    15: ("f", -15),
}
#: ``IGTL_UNIT_SI_BASE_*`` (1-7) and ``IGTL_UNIT_SI_DERIVED_*`` (8-27): code -> symbol. Codes 28-63 are not defined.
UNIT_SYMBOLS: dict[int, str] = {
    1: "m",
    2: "g",
    3: "s",
    4: "A",
    5: "K",
    6: "mol",
    7: "cd",
    8: "rad",
    9: "sr",
    10: "Hz",
    11: "N",
    12: "Pa",
    13: "J",
    14: "W",
    15: "C",
    16: "V",
    17: "F",
    18: "ohm",
    19: "S",
    20: "Wb",
    21: "T",
    22: "H",
    23: "lm",
    24: "lx",
    25: "Bq",
    26: "Gy",
    27: "Sv",
}
_PREFIX_CODE = {sym: code for code, (sym, _) in PREFIXES.items()}
_UNIT_CODE = {sym: code for code, sym in UNIT_SYMBOLS.items()}
_PREFIXES_LONGEST_FIRST = sorted((p for p in _PREFIX_CODE if p), key=len, reverse=True)
_TOKEN = re.compile(r"^([A-Za-z]+)(?:\^(-?\d+))?$")
MAX_FACTORS = 6
MAX_EXPONENT = 7


@dataclass(frozen=True)
class Unit:
    """An OpenIGTLink unit: a prefix and up to six ``(symbol, exponent)`` factors, exponents in [-7, 7], not 0.

    ``Unit()`` is "no unit" (code 0); ``Unit.parse("N*m")``, ``Unit.parse("m/s")``, ``Unit.parse("mm")`` (prefix
    ``"m"``, factor metre). The factors keep their order (the order of the slots on the wire), so
    ``Unit.from_code(u.code) == u``; :meth:`equivalent` compares units whatever the order.
    """

    prefix: str = ""
    factors: tuple[tuple[str, int], ...] = ()

    def __post_init__(self):
        if self.prefix not in _PREFIX_CODE:
            raise ValidationError(
                f"Expected prefix one of {sorted(p for p in _PREFIX_CODE if p)} or '', got {self.prefix!r}"
            )
        factors = tuple(tuple(f) for f in self.factors)
        if len(factors) > MAX_FACTORS:
            raise ValidationError(f"Expected at most {MAX_FACTORS} unit factors (six slots), got {len(factors)}")
        for f in factors:
            if len(f) != 2 or f[0] not in _UNIT_CODE:
                raise ValidationError(f"Expected factors of (symbol in {sorted(_UNIT_CODE)}, exponent), got {f!r}")
            if not isinstance(f[1], int) or isinstance(f[1], bool) or not (0 < abs(f[1]) <= MAX_EXPONENT):
                raise ValidationError(f"Expected the exponent of {f[0]!r} an integer in [-7, 7], not 0, got {f[1]!r}")
        if self.prefix and not factors:
            raise ValidationError(f"Expected a unit for the prefix {self.prefix!r}, got no factor")
        object.__setattr__(self, "factors", factors)

    # ------------------------------------------------------------------ text
    @classmethod
    def parse(cls, text: str) -> Unit:
        """A unit from SI text: factors joined by ``*``, everything after ``/`` in the denominator, exponents as
        ``^n``; an optional prefix on the first factor scales the whole unit (``"mm/s"`` is milli x m/s).
        ``""`` (or ``"1"``) is no unit."""
        if not isinstance(text, str):
            raise ValidationError(f"Expected a unit as text (e.g. 'N*m'), got {text!r}")
        s = text.strip().replace(" ", "").replace("\u00b5", "u")
        if s in ("", "1"):
            return cls()
        num, slash, den = s.partition("/")
        tokens = [(t, 1) for t in num.split("*") if not (slash and t == "1")]
        tokens += [(t, -1) for t in den.split("*")] if slash else []
        prefix, factors = "", []
        for i, (tok, sign) in enumerate(tokens):
            m = _TOKEN.match(tok)
            if m is None:
                raise ValidationError(f"Expected a unit like 'N*m' or 'm/s^2', got {text!r} (cannot read {tok!r})")
            sym, exp = m.group(1), sign * int(m.group(2) or 1)
            if sym not in _UNIT_CODE:
                p = next(
                    (p for p in _PREFIXES_LONGEST_FIRST if sym.startswith(p) and sym[len(p) :] in _UNIT_CODE), None
                )
                if p is None or i > 0 or sign < 0:
                    where = "" if p is None else " (OpenIGTLink's unit has one prefix, on the whole unit: first factor)"
                    raise ValidationError(
                        f"Expected unit symbols in {sorted(_UNIT_CODE)}, got {tok!r} in {text!r}{where}"
                    )
                prefix, sym = p, sym[len(p) :]
            factors.append((sym, exp))
        return cls(prefix, tuple(factors))

    def __str__(self) -> str:
        def part(fs):
            return "*".join(s if abs(e) == 1 else f"{s}^{abs(e)}" for s, e in fs)

        num = [f for f in self.factors if f[1] > 0]
        den = [f for f in self.factors if f[1] < 0]
        text = (part(num) or ("1" if den else "")) + (f"/{part(den)}" if den else "")
        return self.prefix + text

    # ------------------------------------------------------------------ wire
    @property
    def code(self) -> int:
        """The 64-bit wire code (``igtl_unit_pack``)."""
        c = _PREFIX_CODE[self.prefix] << 60
        for i, (sym, exp) in enumerate(self.factors):
            c |= _UNIT_CODE[sym] << (10 * (5 - i) + 4)
            c |= (exp & 0x0F) << (10 * (5 - i))
        return c

    @classmethod
    def from_code(cls, code: int) -> Unit:
        """Decode a wire code (``igtl_unit_unpack``), refusing what the specification does not define:
        prefix 8, unit codes 28-63, exponent -8, an exponent on an empty slot (:class:`MalformedBodyError`)."""
        return _unit_from_code(int(code)) if cls is Unit else cls._from_code(int(code))

    @classmethod
    def _from_code(cls, code: int) -> Unit:
        if not 0 <= code < 1 << 64:
            raise MalformedBodyError(f"Expected a 64-bit unit code, got {code}")
        p = code >> 60
        if p not in PREFIXES:
            raise MalformedBodyError(f"Expected a unit prefix code in {sorted(PREFIXES)}, got {p} (unit {code:#018x})")
        factors = []
        for i in range(MAX_FACTORS):
            u = (code >> (10 * (5 - i) + 4)) & 0x3F
            e = (code >> (10 * (5 - i))) & 0x0F
            e = e - 16 if e & 0x08 else e
            if u == 0:
                if e != 0:
                    raise MalformedBodyError(f"Expected exponent 0 in the empty unit slot {i}, got {e} ({code:#018x})")
                continue
            if u not in UNIT_SYMBOLS:
                raise MalformedBodyError(f"Expected a unit code in 1-27 in slot {i}, got {u} (unit {code:#018x})")
            if not -MAX_EXPONENT <= e <= MAX_EXPONENT or e == 0:
                raise MalformedBodyError(
                    f"Expected a unit exponent in [-7, 7], not 0, in slot {i}, got {e} ({code:#018x})"
                )
            factors.append((UNIT_SYMBOLS[u], e))
        if p and not factors:
            raise MalformedBodyError(f"Expected a unit for the prefix code {p}, got no factor ({code:#018x})")
        return cls(PREFIXES[p][0], tuple(factors))

    # ------------------------------------------------------------------ meaning
    @property
    def scale(self) -> float:
        """The prefix's factor (``1e-3`` for ``"mm"``): a value in this unit times ``scale`` is in the unit without
        its prefix."""
        return 10.0 ** PREFIXES[_PREFIX_CODE[self.prefix]][1]

    def equivalent(self, other: Unit) -> bool:
        """The same unit whatever the order of the factors (``"N*m"`` and ``"m*N"``); the prefix must agree."""

        def dims(u: Unit) -> Counter:
            c: Counter = Counter()
            for s, e in u.factors:
                c[s] += e
            return {k: v for k, v in c.items() if v}

        return self.scale == other.scale and dims(self) == dims(other)


@functools.lru_cache(maxsize=256)
def _unit_from_code(code: int) -> Unit:
    """:meth:`Unit.from_code`, remembered: a stream repeats a few codes (a refused code raises, and is not kept)."""
    return Unit._from_code(code)
