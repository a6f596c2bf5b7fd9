"""How a record's units enter the default priors and boxes: :class:`DataScale` and :data:`PRIOR_UNITS`.

A parameter's default box (``model.default_bounds``) applies to a scale-free
version of it, ``theta / f`` with ``log f`` linear in the logarithms of the
record's rms displacement and force (and, for ``c``, ``beta`` and ``gamma``,
in one exponent), so that the same physical system recorded in mm and N or in
m and kN has the same prior, converted. :func:`scaled_box` gives the outer box
of ``theta`` itself over the exponents' ranges. The prior
(:class:`bayes_bw.likelihood.Prior`), the sampling coordinates and the
estimator's default bounds all use these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DataScale", "PRIOR_UNITS", "scaled_box"]

#: Units of the default prior of each parameter, for records in other units:
#: ``log f = a * log z_rms + b * log x_rms``, with ``b`` growing by ``slope`` per
#: unit of ``partner`` (time stays in seconds). The default box applies to
#: ``theta / f``: alpha in z/x, c in z s^m / x^m, beta and gamma in 1/(x z^(n-1)).
PRIOR_UNITS: dict[str, tuple[float, float, str | None, float, float]] = {
    # name: (a, b, partner, a per partner unit, b per partner unit)
    "alpha": (1.0, -1.0, None, 0.0, 0.0),
    "c": (1.0, 0.0, "m", 0.0, -1.0),
    "beta": (1.0, -1.0, "n", -1.0, 0.0),
    "gamma": (1.0, -1.0, "n", -1.0, 0.0),
}


@dataclass(frozen=True)
class DataScale:
    """The scales of a record: rms of the displacement, of the input velocity and of the force.

    Examples
    --------
    >>> s = DataScale(x=2.0, v=10.0, z=4.0)
    >>> s.to_dict()
    {'x': 2.0, 'v': 10.0, 'z': 4.0}
    """

    x: float = 1.0
    v: float = 1.0
    z: float = 1.0

    def __post_init__(self):
        for k in ("x", "v", "z"):
            val = float(getattr(self, k))
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"DataScale.{k} must be finite and > 0 (the rms of the record's {k}), got {val!r}")
            object.__setattr__(self, k, val)

    @classmethod
    def of(cls, x, xdot, z) -> DataScale:
        """The rms of ``x``, ``xdot`` and ``z`` (arrays of one record)."""
        def rms(a):
            return float(np.sqrt(np.mean(np.square(np.asarray(a, dtype=float)))))
        return cls(x=rms(x), v=rms(xdot), z=rms(z))

    def to_dict(self) -> dict:
        return {"x": self.x, "v": self.v, "z": self.z}


def scaled_box(model, scale: DataScale) -> dict:
    """``name -> (lo, hi)``: the outer box of ``model.default_bounds`` in ``scale``'s units.

    For each parameter of :data:`PRIOR_UNITS`, ``f = exp(const + slope * p)``
    over the partner exponent ``p`` at both ends of its default range, and
    the box ``[lo * f, hi * f]`` over those; the other parameters keep their
    default range.

    Examples
    --------
    >>> from bayes_bw.models import get_model
    >>> box = scaled_box(get_model("bw"), DataScale(x=1e-3, v=1.0, z=50.0))
    >>> [round(v) for v in box["alpha"]]
    [500, 500000]
    """
    bounds = model.default_bounds
    lx, lz = math.log(scale.x), math.log(scale.z)
    out = {name: (float(lo), float(hi)) for name, (lo, hi) in bounds.items()}
    for name, (a, b, partner, da, db) in PRIOR_UNITS.items():
        if name not in bounds:
            continue
        const = a * lz + b * lx
        if partner in bounds:
            slope = da * lz + db * lx
            fs = [math.exp(const + slope * v) for v in bounds[partner]]
        else:
            fs = [math.exp(const)]
        lo, hi = bounds[name]
        cands = [lo * f for f in fs] + [hi * f for f in fs]
        out[name] = (min(cands), max(cands))
    return out
