"""The field's threshold strings (SPEC 4): syntax, background statistics, rounding.

Order of calls: `parse_threshold("10 # 5 > 2.0")` -> `Threshold`; `threshold.level(roi)`
-> the integer threshold over an analysis area; `background_statistics(roi)` gives the
numbers it is computed from; `sampling_risk(roi, threshold)` says how likely the field's
own estimate would round the other way.

The syntax is the field's, exactly: `t [symbol] [N [>|<]] [max eccentricity]`:
- t, a number, then a symbol (attached or after a space; none means `*`): `*` absolute,
  `%` min + t% of (max - min), `#` average + t% of (max - average), `$` average + t,
  `&` median + t, `@` min + t;
- an optional integer N and `>` (keep spots of at least N pixels; the default when the
  sign is left out) or `<` (at most N);
- an optional real, the maximum eccentricity (below 1: no limit). The field does not
  define it in SPEC; this lab reads it as the axis ratio (major / minor, >= 1) of the
  spot's moment ellipse.
There is no letter for the eccentricity: this lab's own filter (the ellipse's
eccentricity sqrt(1 - (minor/major)^2), 0..1) is the keyword `max_ellipse_eccentricity`
of `core.spots.find_spots`, not a token of the string.

The level: the background (min, average or median) is rounded to an integer first; then
`%` and `#` give round((1 - t/100) background + (t/100) max) and `$ & @` background + t
(rounded), `*` t (rounded); rounding is half to even (Free Pascal's `round`; Python's).
The field's median is the largest intensity whose cumulative count is at most half the
pixels (the lowest intensity if the lowest already holds more than half). Minimum and
maximum use every pixel; the field estimates the average and the median from 10,000
pseudo-random pixels, which this lab cannot reproduce: it uses every pixel, and
`sampling_risk` gives the chance that the field's estimate rounds to another background.
This module finds no spots (see `core.spots`).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

SYMBOLS = {"*": "absolute", "%": "min + t% of (max - min)", "#": "average + t% of (max - average)",
           "$": "average + t", "&": "median + t", "@": "min + t"}
FIELD_SAMPLES = 10_000  # pixels the field draws for the average and the median
#: |t| and the eccentricity: finite and at most this (a count or a percentage beyond any
#: 16-bit image); N: at most MAX_PIXEL_COUNT pixels.
MAX_THRESHOLD = 1e6
MAX_PIXEL_COUNT = 10**9
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_SYNTAX = ("expected the field's 't [symbol] [N [>|<]] [max eccentricity]', e.g. '10 #', "
           "'10 # 5 > 2.0', symbols " + " ".join(SYMBOLS))


@dataclass(frozen=True)
class Threshold:
    """A parsed threshold string: value t, symbol, pixel-count limits and the field's
    eccentricity limit (None: none)."""

    t: float
    symbol: str = "*"
    min_pixels: int | None = None  # "N >": keep spots of at least N pixels
    max_pixels: int | None = None  # "N <": keep spots of at most N pixels
    max_eccentricity: float | None = None  # the field's real after N: axis ratio >= 1

    def background(self, roi: np.ndarray) -> int | None:
        """The integer background of the symbol (None for `*`): min, or the average or
        median rounded half to even."""
        if self.symbol == "*":
            return None
        v = np.asarray(roi)
        if self.symbol in "%@":
            return int(v.min())
        if self.symbol in "#$":
            return round(float(v.mean(dtype=float)))
        return field_median(v)

    def level(self, roi: np.ndarray) -> int:
        """The integer threshold over the analysis area roi: (rows, columns)."""
        return self._level(self.background(roi), int(np.max(roi)))

    def _level(self, bg: int | None, mx: int) -> int:
        t = self.t
        if self.symbol == "*":
            return int(round(t))
        if self.symbol in "%#":
            return int(round((1 - t / 100) * bg + (t / 100) * mx))
        return int(round(bg + t))

    def text(self) -> str:
        """The threshold as the field writes it (parse_threshold reads it back)."""
        out = f"{self.t:g} {self.symbol}"
        if self.min_pixels is not None:
            out += f" {self.min_pixels} >"
        elif self.max_pixels is not None:
            out += f" {self.max_pixels} <"
        if self.max_eccentricity is not None:
            out += ("" if self.min_pixels or self.max_pixels else " 0 >") + \
                f" {self.max_eccentricity:g}"
        return out


def parse_threshold(text: str) -> Threshold:
    """Parse the field's threshold syntax (module docstring). ValueError names the token
    and says what was expected; it does not accept this lab's old `E e` token."""
    tokens = str(text).split()
    if not tokens:
        raise ValueError(f"threshold string is empty: {_SYNTAX}")
    m = re.fullmatch(f"({_NUMBER})([*%#$&@]?)", tokens[0])
    if not m:
        raise ValueError(f"threshold {text!r}: value {tokens[0]!r} is not a number; {_SYNTAX}")
    t, sym = float(m.group(1)), m.group(2) or "*"
    if not abs(t) <= MAX_THRESHOLD:  # NaN and 1e999 (inf) too
        raise ValueError(f"threshold {text!r}: value {tokens[0]!r} is not a finite number of at "
                         f"most {MAX_THRESHOLD:g}; {_SYNTAX}")
    rest = tokens[1:]
    if rest and rest[0] in SYMBOLS and not m.group(2):
        sym, rest = rest[0], rest[1:]
    n = sign = ecc = None
    if rest and re.fullmatch(r"\d+", rest[0]):
        if len(rest[0]) > 10 or int(rest[0]) > MAX_PIXEL_COUNT:
            raise ValueError(f"threshold {text!r}: pixel count {rest[0]!r} above "
                             f"{MAX_PIXEL_COUNT:g}; {_SYNTAX}")
        n, rest = int(rest[0]), rest[1:]
        sign = ">"
        if rest and rest[0] in "<>":
            sign, rest = rest[0], rest[1:]
    if rest and re.fullmatch(_NUMBER, rest[0]):
        ecc, rest = float(rest[0]), rest[1:]
        if not abs(ecc) <= MAX_THRESHOLD:
            raise ValueError(f"threshold {text!r}: eccentricity {ecc!r} is not a finite "
                             f"number of at most {MAX_THRESHOLD:g}; {_SYNTAX}")
    if rest:
        hint = ("; the lab's ellipse-eccentricity filter is the option "
                "max_ellipse_eccentricity, not a token" if rest[-1] == "e" else "")
        raise ValueError(f"threshold {text!r}: unexpected {' '.join(rest)!r}; {_SYNTAX}{hint}")
    return Threshold(t, sym, n if sign == ">" else None, n if sign == "<" else None,
                     ecc if ecc is not None and ecc >= 1 else None)


def field_median(values: np.ndarray) -> int:
    """The field's median of integer values (any shape): the largest intensity whose
    cumulative count is at most half of them, or the lowest intensity if it already
    holds more than half."""
    v = np.asarray(values).ravel().astype(np.int64)
    lo = int(v.min())
    cum = np.cumsum(np.bincount(v - lo))  # cum[k]: count of values <= lo + k
    above = np.flatnonzero(2 * cum > v.size)  # never empty: cum[-1] = v.size
    return lo + max(int(above[0]) - 1, 0)


def background_statistics(roi: np.ndarray) -> dict:
    """min, max, average (exact, float) and the field's median of roi, over every pixel."""
    v = np.asarray(roi)
    return {"min": int(v.min()), "max": int(v.max()), "average": float(v.mean(dtype=float)),
            "median": field_median(v), "pixels": int(v.size)}


def _phi(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2))


def sampling_risk(roi: np.ndarray, threshold: Threshold) -> tuple[float, int | None]:
    """(probability, other background): how likely the field's estimate from 10,000
    random pixels rounds the average or median to another integer than every pixel does,
    and the likeliest other value (None where it cannot: `*`, `%`, `@`). Normal
    approximation of the sampling; it does not model the field's generator."""
    v = np.asarray(roi).ravel().astype(float)
    n = FIELD_SAMPLES
    if threshold.symbol in "#$":
        mean = v.mean()
        se = v.std() / math.sqrt(n)
        edge = math.floor(mean) + 0.5  # the nearest rounding edges are k +- 0.5
        lo_edge, hi_edge = (edge - 1, edge) if mean < edge else (edge, edge + 1)
        p_lo, p_hi = (_phi((lo_edge - mean) / se), 1 - _phi((hi_edge - mean) / se)) \
            if se > 0 else (0.0, 0.0)
        b = round(mean)
        return (p_lo + p_hi, b - 1 if p_lo > p_hi else b + 1)
    if threshold.symbol == "&":
        med = field_median(v)
        f_at = float(np.mean(v <= med))  # <= 1/2 unless med is the lowest
        f_next = float(np.mean(v <= med + 1))  # > 1/2
        se = 0.5 / math.sqrt(n)
        p_lower = 1 - _phi((0.5 - f_at) / se) if f_at <= 0.5 and med > v.min() else 0.0
        p_higher = _phi((0.5 - f_next) / se)
        return (p_lower + p_higher, med - 1 if p_lower > p_higher else med + 1)
    return (0.0, None)
