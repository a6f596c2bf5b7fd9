"""Plain-text formatting of numbers for the report and its checks.

Every function returns plain text (no markup): a true minus sign, powers of
ten as Unicode superscripts (``5.4×10⁻⁵``), a narrow no-break space before
a percent sign (``4.7 %``), and ``–`` for a missing or non-finite value where
a table cell or a sentence needs one. HTML escaping is the template's job.
"""

from __future__ import annotations

import math

#: Display symbol of each sampled coordinate.
LABELS = {"c": "c", "m": "m", "alpha": "α", "beta": "β", "gamma": "γ", "n": "n", "eps": "ε"}

_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
#: Shown for a missing or non-finite number.
NA = "–"


def label(name: str) -> str:
    """Display symbol of a coordinate (``alpha`` -> ``α``); unknown names unchanged."""
    return LABELS.get(name, name)


def _finite(x) -> bool:
    try:
        return x is not None and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def plain(x, sig: int = 4) -> str:
    """``sig`` significant digits, no exponent for 1e-4 <= |x| < 1e6 (ASCII: ``-1.5e-05``, ``n/a``)."""
    if x is None:
        return "n/a"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "n/a"
    if not math.isfinite(x):
        return "inf" if x > 0 else ("-inf" if x < 0 else "n/a")
    if x == 0:
        return "0"
    if 1e-4 <= abs(x) < 1e6:
        decimals = max(0, sig - 1 - math.floor(math.log10(abs(x))))
        s = f"{x:.{decimals}f}"
        # rounding may add a digit (9.9996 -> 10.000): trim to sig digits
        if "." in s and len(s.replace("-", "").replace(".", "").lstrip("0")) > sig:
            s = s[:-1]
        return s
    return f"{x:.{sig - 1}e}"


def num(x, sig: int = 4) -> str:
    """``sig`` significant digits, true minus sign, powers of ten as superscripts; ``–`` when missing."""
    s = plain(x, sig)
    if s == "n/a":
        return NA
    if "e" in s and s not in ("inf", "-inf"):
        mant, exp = s.split("e")
        s = f"{mant}×10" + str(int(exp)).translate(_SUPERSCRIPT)
    return s.replace("-", "−")


def decimals_for(sd) -> int | None:
    """Decimals that show a value to the second significant digit of its sd."""
    if not _finite(sd) or float(sd) <= 0:
        return None
    return int(min(12, max(0, 1 - math.floor(math.log10(float(sd))))))


def val(x, sd, sig: int = 4) -> str:
    """``x`` to the second significant digit of ``sd`` (``num(x, sig)`` without a usable sd)."""
    d = decimals_for(sd)
    if d is None or not _finite(x):
        return num(x, sig)
    ax = abs(float(x))
    if ax != 0 and (ax < 1e-4 or ax >= 1e6):
        return num(x, sig)
    return f"{float(x):.{d}f}".replace("-", "−")


def pc(x, digits: int = 0) -> str:
    """Percentage with a narrow no-break space and a true minus sign (``4.7 %``); ``n/a`` when missing."""
    if not _finite(x):
        return "n/a"
    return f"{100 * float(x):.{digits}f}\u202f%".replace("-", "−")


def pct(x, digits: int = 2) -> str:
    """Like :func:`pc` with two decimals, ``–`` when missing."""
    return pc(x, digits) if _finite(x) else NA


def short(x) -> str:
    """Compact number for settings and bounds (``0.05``, ``10``, ``1e-03``), true minus sign."""
    if not _finite(x):
        return "n/a" if x is None else str(x)
    return f"{float(x):g}".replace("-", "−")


def count(x) -> str:
    """A count or ESS as an integer (``1660``), ``–`` when not finite."""
    return f"{float(x):.0f}" if _finite(x) else NA


def size(n: int) -> str:
    """File size in decimal units (``4.9 kB``)."""
    n = float(n)
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"
