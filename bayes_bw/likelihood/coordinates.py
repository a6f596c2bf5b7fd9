"""Sampling coordinates: where the walkers move, chosen for the posterior's geometry.

The prior and the likelihood are defined in the paper's parameters
``theta = (c, m, alpha, beta, gamma, n, eps)``; the walkers of the sampler move
in coordinates ``u`` in which the posterior is closer to a straight, round
ellipsoid, and :class:`SampledTarget` evaluates

.. math:: \\log p_u(u) = \\log p(\\theta(u)) + \\log \\bigl|\\det \\partial\\theta / \\partial u\\bigr|,

the log-posterior of ``theta`` plus the exact log-Jacobian: draws of ``u``
mapped back by :meth:`Coordinates.from_sampling` are draws of the posterior of
``theta``. Results, summaries and stored draws are in the paper's parameters.

Each coordinate has a transform of one of three kinds, with a scale ``f``
that may depend on one exponent coordinate (``m`` or ``n``, which are not
transformed themselves):

* ``identity``: ``u = theta``;
* ``linear``: ``u = theta / f``;
* ``log``: ``u = log(theta / f)`` (theta > 0 on the whole prior support);

with ``log f = const + slope * partner``. The Jacobian is triangular (each
``theta_i`` depends on ``u_i`` and on an untransformed exponent), so
``log |det| = sum_i log |d theta_i / d u_i|``: ``log f`` for ``linear`` and
``log theta`` for ``log``.

The default (:func:`default_coordinates`, name ``"scale-free"``) uses the
record's scales (:class:`DataScale`: rms of x, of the input velocity and of z):

* ``log_c_v = log(c v_rms^m / z_rms)``: the log of the damping force at the
  record's rms velocity relative to the rms force. In ``c`` the ``(c, m)``
  posterior is a curved ridge where ``c`` is poorly determined (the Table 6
  set at 3 Hz: 23 % relative sd, corr(c, m) = -0.99); in log c it is straight;
* ``log_alpha_s = log(alpha x_rms / z_rms)``;
* ``beta_s = beta x_rms z_rms^(n - 1)`` and ``gamma_s`` alike (dimensionless);
* ``log_eps``; ``m`` and ``n`` as they are.

Every one of these is unchanged when x and z are converted to other units,
so a record in mm and N gives the same chain as in m and kN (up to rounding).
A coordinate whose prior admits non-positive values (e.g. ``c`` with a prior
reaching below 0, or ``alpha`` with neither a positive prior nor the
``alpha>0`` constraint) is sampled linearly instead of in log.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..models.units import DataScale

__all__ = ["DataScale", "Transform", "Coordinates", "SampledTarget", "default_coordinates", "COORDINATE_CHOICES"]

#: Names accepted by ``coordinates=`` of :func:`bayes_bw.sampler.sample` and :func:`bayes_bw.joint.sample_joint`.
COORDINATE_CHOICES = ("scale-free", "log", "paper")


@dataclass(frozen=True)
class Transform:
    """The transform of one coordinate (see the module notes).

    ``name`` is the sampled coordinate's name; ``log f = const + slope * theta[partner]``.
    """

    param: str
    name: str
    kind: str = "identity"
    const: float = 0.0
    slope: float = 0.0
    partner: str | None = None

    def __post_init__(self):
        if self.kind not in ("identity", "linear", "log"):
            raise ValueError(f"transform kind must be 'identity', 'linear' or 'log', got {self.kind!r}")

    def to_dict(self) -> dict:
        return {"param": self.param, "name": self.name, "kind": self.kind, "const": float(self.const),
                "slope": float(self.slope), "partner": self.partner}


class Coordinates:
    """A bijection between the paper's parameters and the sampling coordinates.

    Parameters
    ----------
    params : sequence of str
        The coordinates in the paper's parameters (e.g. ``LogPosterior.names``).
    transforms : sequence of Transform
        At most one per parameter; the others are sampled as they are. A
        partner must be an untransformed parameter.
    name : str
        Recorded with the run and in the resume fingerprint.

    Examples
    --------
    >>> co = Coordinates(("c", "m"), [Transform("c", "log_c", "log")], name="log")
    >>> th = np.array([[0.05, 0.6]])
    >>> bool(np.allclose(co.from_sampling(co.to_sampling(th)), th))
    True
    """

    def __init__(self, params: Sequence[str], transforms: Sequence[Transform] = (), name: str = "custom"):
        self.params = tuple(params)
        by = {t.param: t for t in transforms}
        unknown = [p for p in by if p not in self.params]
        if unknown:
            raise ValueError(f"transform of unknown parameter {unknown[0]!r}; parameters are {self.params}")
        self.transforms = tuple(by.get(p, Transform(p, p)) for p in self.params)
        self._idx = {p: i for i, p in enumerate(self.params)}
        for t in self.transforms:
            if t.partner is not None:
                if t.partner not in self._idx or by.get(t.partner, Transform(t.partner, t.partner)).kind != "identity":
                    raise ValueError(f"the partner {t.partner!r} of {t.param!r} must be an untransformed parameter")
        self.name = str(name)
        self.names = tuple(t.name for t in self.transforms)

    @property
    def ndim(self) -> int:
        return len(self.params)

    @property
    def is_identity(self) -> bool:
        return all(t.kind == "identity" for t in self.transforms)

    def _log_f(self, t: Transform, cols: np.ndarray) -> np.ndarray | float:
        if t.partner is None:
            return t.const
        return t.const + t.slope * cols[:, self._idx[t.partner]]

    def to_sampling(self, theta) -> np.ndarray:
        """Sampling coordinates of rows of parameters, shape (W, ndim) (NaN where a log meets theta <= 0)."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))
        u = th.copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, t in enumerate(self.transforms):
                if t.kind == "linear":
                    u[:, i] = th[:, i] * np.exp(-self._log_f(t, th))
                elif t.kind == "log":
                    u[:, i] = np.where(th[:, i] > 0, np.log(np.where(th[:, i] > 0, th[:, i], 1.0)), np.nan) \
                        - self._log_f(t, th)
        return u

    def from_sampling(self, u) -> np.ndarray:
        """Parameters of rows of sampling coordinates, shape (W, ndim)."""
        uu = np.atleast_2d(np.asarray(u, dtype=float))
        th = uu.copy()  # the partners are untransformed: their columns are the same in u and theta
        with np.errstate(over="ignore", invalid="ignore"):
            for i, t in enumerate(self.transforms):
                if t.kind == "linear":
                    th[:, i] = uu[:, i] * np.exp(self._log_f(t, uu))
                elif t.kind == "log":
                    th[:, i] = np.exp(uu[:, i] + self._log_f(t, uu))
        return th

    def log_jacobian(self, u) -> np.ndarray:
        """``log |det d theta / d u|`` of each row, shape (W,)."""
        uu = np.atleast_2d(np.asarray(u, dtype=float))
        out = np.zeros(uu.shape[0])
        for i, t in enumerate(self.transforms):
            if t.kind == "linear":
                out = out + self._log_f(t, uu)
            elif t.kind == "log":
                out = out + uu[:, i] + self._log_f(t, uu)
        return out

    def to_dict(self) -> dict:
        """JSON-serialisable description (stored with a run and in the resume fingerprint)."""
        return {"name": self.name, "names": list(self.names), "transforms": [t.to_dict() for t in self.transforms]}

    def __repr__(self) -> str:
        return f"Coordinates({self.name!r}: {', '.join(self.names)})"


def _positive(prior, name: str) -> bool:
    """Whether the prior support of ``name`` lies in theta >= 0 (theta = 0 has prior probability 0)."""
    bp = prior.bounds.get(name)
    if bp is None:
        return False
    return bp.low >= 0 or (name == "alpha" and "alpha>0" in prior.constraints)


def default_coordinates(prior, scale: DataScale | None = None, kind: str = "scale-free",
                        names: Sequence[str] | None = None) -> Coordinates:
    """The sampling coordinates of a prior's coordinates (see the module notes).

    Parameters
    ----------
    prior : Prior
    scale : DataScale, optional
        The record's scales (default: all 1).
    kind : {"scale-free", "log", "paper"}
        ``"scale-free"``: the default of the module notes; ``"log"``: log c and
        log eps only (no scales); ``"paper"``: the paper's parameters as they are.
    names : sequence of str, optional
        The coordinates (default ``prior.names``); names starting ``eps`` are
        noise levels, names starting ``sigma`` additive noise sds (both
        log-sampled except under ``"paper"``; sigma over rms z).
    """
    if kind not in COORDINATE_CHOICES:
        raise ValueError(f"coordinates must be one of {', '.join(COORDINATE_CHOICES)} or a Coordinates, "
                         f"got {kind!r}")
    names = tuple(prior.names if names is None else names)
    s = scale or DataScale()
    lx, lv, lz = math.log(s.x), math.log(s.v), math.log(s.z)
    out = []
    if kind == "paper":
        return Coordinates(names, (), name="paper")
    for p in names:
        if p.startswith("eps"):
            out.append(Transform(p, f"log_{p}", "log"))
        elif p.startswith("sigma") and _positive(prior, p):  # an additive noise sd, in units of rms z
            out.append(Transform(p, f"log_{p}_s", "log", const=lz))
    if kind == "log":
        if "c" in names and _positive(prior, "c"):
            out.append(Transform("c", "log_c", "log"))
        return Coordinates(names, out, name="log")
    if "c" in names:
        has_m = "m" in names
        tr = ("log", "log_c_v") if _positive(prior, "c") else ("linear", "c_v")
        out.append(Transform("c", tr[1], tr[0], const=lz, slope=-lv if has_m else 0.0,
                             partner="m" if has_m else None))
    if "alpha" in names:
        tr = ("log", "log_alpha_s") if _positive(prior, "alpha") else ("linear", "alpha_s")
        out.append(Transform("alpha", tr[1], tr[0], const=lz - lx))
    for p in ("beta", "gamma"):
        if p in names:
            has_n = "n" in names
            # beta x z^(n-1) is dimensionless: theta = u * exp((lz - lx) - n lz)
            out.append(Transform(p, f"{p}_s", "linear", const=lz - lx, slope=-lz if has_n else 0.0,
                                 partner="n" if has_n else None))
    return Coordinates(names, out, name="scale-free")


_UNBUILT = object()


class SampledTarget:
    """The log-posterior in sampling coordinates: ``log p(theta(u)) + log |J(u)|`` (vectorized, picklable).

    Parameters
    ----------
    target : LogDensity
        A log-posterior in the paper's parameters (its ``names`` are the
        coordinates' ``params``), e.g. a :class:`~bayes_bw.likelihood.LogPosterior`.
    coordinates : Coordinates

    Notes
    -----
    For a :class:`~bayes_bw.likelihood.LogPosterior` the call is one compiled
    function and the kernel (:mod:`bayes_bw.likelihood._compiled`: the same
    values to the last bits of ``exp`` and ``log``); other targets, and
    :meth:`reference` always, take the Python path.
    """

    def __init__(self, target, coordinates: Coordinates):
        if tuple(coordinates.params) != tuple(target.names):
            raise ValueError(f"coordinates are for {coordinates.params}, the target's coordinates are "
                             f"{tuple(target.names)}")
        self.target = target
        self.coordinates = coordinates
        self.names = coordinates.names
        self._compiled = _UNBUILT

    @property
    def ndim(self) -> int:
        return len(self.names)

    def to_sampling(self, theta) -> np.ndarray:
        return self.coordinates.to_sampling(theta)

    def from_sampling(self, u) -> np.ndarray:
        return self.coordinates.from_sampling(u)

    def log_theta_density(self, u, log_prob) -> np.ndarray:
        """The log-posterior of ``theta(u)`` from the log-density ``log_prob`` of ``u`` (same shape)."""
        lp = np.asarray(log_prob, dtype=float)
        uu = np.asarray(u, dtype=float)
        jac = self.coordinates.log_jacobian(uu.reshape(-1, uu.shape[-1])).reshape(lp.shape)
        return lp - jac

    def fingerprint(self) -> dict:
        """The target's fingerprint with the coordinates (a chain is resumed only in the same coordinates)."""
        fp = dict(self.target.fingerprint())
        fp["sampling_names"] = list(self.names)
        fp["coordinates"] = self.coordinates.to_dict()
        return fp

    def __call__(self, u):
        arr = np.asarray(u, dtype=float)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        if arr.shape[1] != self.ndim:
            raise ValueError(f"coords must have {self.ndim} columns ({', '.join(self.names)}), got {arr.shape[1]}")
        fast = self.compiled
        if fast is not None:
            lp = fast(np.ascontiguousarray(arr))
        else:
            lp = self.reference(arr)
        return float(lp[0]) if single else lp

    @property
    def compiled(self):
        """The compiled log-density (:func:`~bayes_bw.likelihood._compiled.compiled_density`), None where
        only the Python path (:meth:`reference`) applies; built at the first call."""
        fast = getattr(self, "_compiled", _UNBUILT)
        if fast is _UNBUILT:
            from ._compiled import compiled_density

            fast = self._compiled = compiled_density(self.target, self.coordinates)
        return fast

    def reference(self, arr) -> np.ndarray:
        """The log-density of rows ``arr`` (W, ndim) in Python: the coordinates' map and Jacobian and the
        target's own call (what the compiled path reproduces)."""
        th = self.coordinates.from_sampling(arr)
        lp = np.asarray(self.target(th), dtype=float) + self.coordinates.log_jacobian(arr)
        lp[~np.isfinite(lp)] = -np.inf
        return lp

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_compiled", None)  # rebuilt at the first call where it is unpickled
        return state

    def __repr__(self) -> str:
        return f"SampledTarget({self.target!r}, {self.coordinates!r})"
