"""The hysteresis models of the paper and their parameters.

Three models, each a specification that knows its parameter names, default
bounds and equations, and simulates through the compiled kernels of
:mod:`bayes_bw.models._kernels`:

* :class:`BoucWen` -- Eq. 2, ``theta = (alpha, beta, gamma, n)``;
* :class:`CoupledBoucWen` -- Eq. 5, ``theta = (c, m, alpha, beta, gamma, n)``,
  the damping term inside the Bouc--Wen state;
* :class:`GeneralizedBoucWen` -- Eq. 6a--c, the paper's "present model" and the
  default, same six parameters, damping added outside the Bouc--Wen state.

All three identify the *nonlinear restoring force* ``z`` of Eq. 1,
``f = k x + k_n z``, which has the units of displacement;
:func:`restoring_force` and :func:`z_from_force` convert.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numba
import numpy as np

from .._validation import as_float
from ..excitation import Excitation
from . import _kernels

__all__ = [
    "Parameters",
    "HysteresisModel",
    "BoucWen",
    "CoupledBoucWen",
    "GeneralizedBoucWen",
    "Simulation",
    "get_model",
    "MODELS",
    "restoring_force",
    "z_from_force",
]

#: Parameters that must be strictly positive (the exponents).
POSITIVE = frozenset({"m", "n"})
#: A parameter set that blows up at the default substeps is simulated once more
#: with this many times the substeps before it counts as blown up. Explicit RK4
#: is unstable for stiff sets (n |z|^(n-1) (|beta| + |gamma|) |xdot| h above
#: ~2.8, e.g. large n and beta with beta + gamma ~ 0), whose bounded solution
#: would otherwise come out as NaN; truly unbounded sets stay NaN.
RETRY_FACTOR = 4


class Parameters(Mapping):
    """Named parameter values in the paper's order.

    Parameters
    ----------
    names : sequence of str
        The model's parameter names, in order (e.g. ``GeneralizedBoucWen.param_names``).
    values : mapping or array_like
        ``name -> value`` (every name, no others) or a sequence in ``names`` order.

    Raises
    ------
    ValueError
        For a missing, unknown, non-finite or out-of-domain value
        (``m <= 0`` or ``n <= 0``); the message names the parameter.

    Examples
    --------
    >>> from bayes_bw import GeneralizedBoucWen
    >>> p = GeneralizedBoucWen().params(c=0.05, m=0.6, alpha=1.0, beta=0.8, gamma=0.2, n=3.0)
    >>> p["beta"], p.to_array().shape
    (0.8, (6,))
    """

    __slots__ = ("_names", "_values")

    def __init__(self, names, values):
        self._names = tuple(names)
        if isinstance(values, Mapping):
            unknown = [k for k in values if k not in self._names]
            if unknown:
                raise ValueError(
                    f"unknown parameter {unknown[0]!r}; expected names {', '.join(self._names)}"
                )
            missing = [k for k in self._names if k not in values]
            if missing:
                raise ValueError(
                    f"missing parameter {missing[0]!r}; expected names {', '.join(self._names)}"
                )
            raw = [values[k] for k in self._names]
        else:
            try:
                arr = np.asarray(values, dtype=float)
            except (TypeError, ValueError):
                raise TypeError(
                    f"parameter values must be a mapping or a sequence of {len(self._names)} numbers in the "
                    f"order ({', '.join(self._names)}), got {values!r:.60}"
                ) from None
            if arr.shape != (len(self._names),):
                raise ValueError(
                    f"parameter array must have shape ({len(self._names)},) for names "
                    f"({', '.join(self._names)}), got shape {arr.shape}"
                )
            raw = list(arr)
        vals = []
        for name, v in zip(self._names, raw):
            v = as_float(f"parameter {name}", v)
            if name in POSITIVE and v <= 0:
                raise ValueError(f"parameter {name} must be > 0, got {v!r}")
            vals.append(v)
        self._values = tuple(vals)

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def __getitem__(self, key: str) -> float:
        try:
            return self._values[self._names.index(key)]
        except ValueError:
            raise KeyError(key) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def to_array(self) -> np.ndarray:
        """Values as a float array in the paper's order."""
        return np.array(self._values)

    def to_dict(self) -> dict[str, float]:
        return dict(zip(self._names, self._values))

    def replace(self, **changes) -> Parameters:
        """A copy with some values changed (validated again)."""
        d = self.to_dict()
        d.update(changes)
        return Parameters(self._names, d)

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v:.6g}" for k, v in zip(self._names, self._values))
        return f"Parameters({body})"

    def __eq__(self, other) -> bool:
        if isinstance(other, Parameters):
            return self._names == other._names and self._values == other._values
        return NotImplemented

    def __hash__(self) -> int:
        return hash((self._names, self._values))


@dataclass(frozen=True)
class Simulation:
    """Result of :meth:`HysteresisModel.simulate`.

    Attributes
    ----------
    t : ndarray, shape (N,)
    z : ndarray, shape (N,)
        Total nonlinear restoring force.
    z_bw : ndarray, shape (N,)
        The Bouc--Wen part (for Eq. 5, the integrated state without the
        instantaneous damping term).
    z_md : ndarray, shape (N,)
        The damping part ``c |xdot|^m sgn(xdot)`` (zeros for Eq. 2).
    finite : bool
        False when the state blew up (z is NaN from then on).
    """

    t: np.ndarray
    z: np.ndarray
    z_bw: np.ndarray
    z_md: np.ndarray
    finite: bool


class HysteresisModel:
    """Base class: a model specification. Use a subclass."""

    name: str = ""
    code: int = -1
    param_names: tuple[str, ...] = ()
    #: Default bounds per parameter, in the units of Section 3.4 (x and z of order 1).
    default_bounds: dict[str, tuple[float, float]] = {}
    equations: str = ""

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def params(self, values=None, /, **kwargs) -> Parameters:
        """Build a validated :class:`Parameters` for this model.

        Accepts a mapping, an array in ``param_names`` order, an existing
        :class:`Parameters`, or keyword arguments.
        """
        if values is None:
            values = kwargs
        elif kwargs:
            raise TypeError("give either values or keyword arguments, not both")
        if isinstance(values, Parameters) and values.names != self.param_names:
            values = values.to_dict()
        return Parameters(self.param_names, values)

    def _full_theta(self, p: Parameters) -> np.ndarray:
        """Six-vector ``(c, m, alpha, beta, gamma, n)`` for the kernel."""
        a = p.to_array()
        if self.code == _kernels.BOUC_WEN:
            return np.concatenate([[0.0, 1.0], a])
        return a

    def substeps_for(self, thetas, excitation: Excitation) -> np.ndarray:
        """Default Runge--Kutta substeps per sample interval of each parameter set.

        Parameters
        ----------
        thetas : array_like, shape (P, k) or (k,), or Parameters
            Parameter sets, columns in ``param_names`` order.
        excitation : Excitation

        Returns
        -------
        ndarray of int, shape (P,)
            :meth:`Excitation.substeps_for` of the stick length
            ``L = (alpha / (beta + gamma))^(1/n) / alpha``.

        Notes
        -----
        On a loading branch the Bouc--Wen state follows the stick line
        ``z = alpha x`` until it bends onto the bound
        ``z_bound = (alpha / (beta + gamma))^(1/n)``, which it meets after a
        displacement ``L``; in units of ``L`` and ``z_bound`` the branches of
        Eq. 2 depend only on ``n`` and ``(beta - gamma) / (beta + gamma)``,
        and the step error of RK4 is a function of the step's displacement
        over ``L``. Without a bound (``beta + gamma <= 0``, ``alpha <= 0``, or
        non-finite values) ``L`` is infinite and the displacement range of the
        input sets the scale (measured only for bounded sets). The damping
        term (Eq. 3) is left out: Eq. 6 adds it in closed form; inside the
        state of Eq. 5 it can matter (1.3e-6 for the Table 5 3 Hz row at
        x0 = 2, 7 Hz, where ``c |xdot|^m`` reaches 0.85).
        """
        if isinstance(thetas, Parameters):
            thetas = self.params(thetas).to_array()
        th = np.atleast_2d(np.asarray(thetas, dtype=float))
        if th.shape[1] != self.n_params:
            raise ValueError(f"thetas must have {self.n_params} columns ({', '.join(self.param_names)}), "
                             f"got shape {th.shape}")
        return excitation.substeps_for(_stick_length(th[:, -4:]))

    def _integrate(self, th6, excitation, z0, s_rows, nthreads):
        """Total z (P, N) of kernel rows ``th6`` on grids of ``s_rows`` substeps each."""
        if s_rows.size == 0 or s_rows.min() == s_rows.max():  # the usual case: one grid
            g = excitation.integration_grid(int(s_rows[0]) if s_rows.size else None)
            return _kernels.simulate_batch(self.code, th6, z0, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample,
                                           nthreads)
        levels, inverse = np.unique(s_rows, return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        grids = [excitation.integration_grid(int(s)) for s in levels]
        group_start = np.concatenate([[0], np.cumsum(np.bincount(inverse, minlength=levels.size))])
        h_start = np.concatenate([[0], np.cumsum([g.h.size for g in grids])])
        z_sorted = _kernels.simulate_batch_grids(
            self.code, np.ascontiguousarray(th6[order]), group_start.astype(np.int64), z0,
            np.concatenate([g.h for g in grids]), h_start.astype(np.int64),
            np.concatenate([g.v_node for g in grids]), np.concatenate([g.v_mid for g in grids]),
            np.ascontiguousarray(np.stack([g.sample_node for g in grids])), grids[0].v_sample, nthreads,
        )
        z = np.empty_like(z_sorted)
        z[order] = z_sorted
        return z

    def simulate(self, params, excitation: Excitation, *, z0: float = 0.0,
                 substeps: int | None = None) -> Simulation:
        """Simulate the nonlinear restoring force for one parameter set.

        Parameters
        ----------
        params : Parameters or mapping
            ``name -> value`` in this model's names.
        excitation : Excitation
            The input displacement.
        z0 : float
            Initial Bouc--Wen state at ``t[0]``.
        substeps : int, optional
            Runge--Kutta steps per sample interval (default :meth:`substeps_for`).

        Returns
        -------
        Simulation
        """
        p = self.params(params)
        _check_excitation(excitation)
        z0 = as_float("z0", z0)
        if substeps is None:
            g = excitation.integration_grid(int(self.substeps_for(p.to_array(), excitation)[0]))
        else:
            g = excitation.integration_grid(substeps)
        theta = self._full_theta(p)
        z, zbw = _kernels.simulate_components(self.code, theta, z0, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample)
        if substeps is None and not np.isfinite(z[-1]):
            g = excitation.integration_grid(RETRY_FACTOR * g.substeps)
            z, zbw = _kernels.simulate_components(
                self.code, theta, z0, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample
            )
        if self.code == _kernels.BOUC_WEN:
            zmd = np.zeros_like(z)
        else:
            zmd = z - zbw
        return Simulation(t=excitation.t, z=z, z_bw=zbw, z_md=zmd, finite=bool(np.all(np.isfinite(z))))

    def simulate_batch(self, thetas, excitation: Excitation, *, z0: float = 0.0,
                       substeps: int | None = None) -> np.ndarray:
        """Simulate many parameter sets in one compiled, parallel call.

        Parameters
        ----------
        thetas : array_like, shape (P, k)
            One parameter set per row, columns in ``param_names`` order.
            Rows are not validated (a sampler passes proposals straight in):
            a row whose state blows up, or with ``m <= 0`` / ``n <= 0``, gives
            NaN or a meaningless row, never an exception. With the default
            ``substeps`` a row that blows up is retried once with
            ``RETRY_FACTOR`` times the substeps (stiff sets, see there).
        excitation : Excitation
        z0 : float
            Initial Bouc--Wen state.
        substeps : int, optional
            Runge--Kutta steps per sample interval for every row. Default: each
            row its own, :meth:`substeps_for` (rows needing different grids are
            still integrated in one parallel call), so a row's z does not
            depend on the other rows of the batch.

        Returns
        -------
        ndarray, shape (P, N)
            Total z of each parameter set (shape ``(0, N)`` for ``P = 0``).
        """
        try:
            th = np.asarray(thetas, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(
                f"thetas must be a numeric array of shape (P, {self.n_params}), got {thetas!r:.60}"
            ) from None
        if th.ndim != 2 or th.shape[1] != self.n_params:
            raise ValueError(
                f"thetas must have shape (P, {self.n_params}) with columns "
                f"({', '.join(self.param_names)}), got shape {th.shape}"
            )
        _check_excitation(excitation)
        z0 = as_float("z0", z0)
        if th.shape[0] == 0:  # no parameter sets: no simulations (the kernel splits rows over threads)
            if substeps is not None:
                excitation.integration_grid(substeps)  # still validate substeps
            return np.empty((0, excitation.n_samples))
        if self.code == _kernels.BOUC_WEN:
            th = np.column_stack([np.zeros(th.shape[0]), np.ones(th.shape[0]), th])
        th = np.ascontiguousarray(th)
        nthreads = numba.get_num_threads()
        if substeps is not None:
            g = excitation.integration_grid(substeps)
            return _kernels.simulate_batch(self.code, th, z0, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample,
                                           nthreads)
        s_rows = excitation.substeps_for(_stick_length(th[:, 2:]))
        z = self._integrate(th, excitation, z0, s_rows, nthreads)
        if z.shape[1]:
            bad = np.flatnonzero(~np.isfinite(z[:, -1]))  # NaN persists to the last sample
            if bad.size:
                z[bad] = self._integrate(np.ascontiguousarray(th[bad]), excitation, z0,
                                         RETRY_FACTOR * s_rows[bad], nthreads)
        return z

    def loglik_batch(self, thetas, excitation: Excitation, z_obs, noise_code: int, noise_pars, floor: float, *,
                     z0: float = 0.0, substeps: int | None = None, first: int = 0) -> np.ndarray:
        """Gaussian log-likelihood of ``z_obs`` for many parameter sets, simulated and reduced in one compiled call.

        The compiled counterpart of :meth:`simulate_batch` followed by a sum of
        Gaussian log densities (:func:`bayes_bw.models._kernels.loglik_batch`):
        rows are not validated, a blown-up row is retried like there and is
        ``-inf`` if it blows up again.

        Parameters
        ----------
        thetas : array_like, shape (P, k)
        excitation : Excitation
        z_obs : ndarray, shape (N,)
            The measured output.
        noise_code : int
            ``_kernels.NOISE_EQ15``, ``NOISE_ADDITIVE`` or ``NOISE_MIXED``.
        noise_pars : ndarray, shape (P, 2)
            ``(eps, sigma)`` of each row.
        floor : float
            Variance floor of ``NOISE_EQ15``.
        z0, substeps
            As in :meth:`simulate_batch`.
        first : int
            Samples before this index are simulated but left out of the sum.

        Returns
        -------
        ndarray, shape (P,)
        """
        th = np.asarray(thetas, dtype=float)
        if self.code == _kernels.BOUC_WEN:
            th = np.column_stack([np.zeros(th.shape[0]), np.ones(th.shape[0]), th])
        th = np.ascontiguousarray(th)
        pars = np.ascontiguousarray(noise_pars, dtype=float)
        z_obs = np.ascontiguousarray(z_obs, dtype=float)
        nt = numba.get_num_threads()

        def reduce(rows, s):
            g = excitation.integration_grid(s)
            sub_th = th if rows is None else np.ascontiguousarray(th[rows])
            sub_pars = pars if rows is None else np.ascontiguousarray(pars[rows])
            return _kernels.loglik_batch(self.code, sub_th, float(z0), g.h, g.v_node, g.v_mid, g.sample_node,
                                         g.v_sample, int(noise_code), sub_pars, float(floor), z_obs, int(first), nt)

        if substeps is not None:
            excitation.integration_grid(substeps)  # validates substeps
            ll = reduce(None, int(substeps))
            ll[np.isnan(ll)] = -np.inf
            return ll
        # each row its own substeps (the amplitude-aware rule of simulate_batch), one call per distinct count
        s_rows = excitation.substeps_for(_stick_length(th[:, 2:]))
        if not s_rows.size:
            ll = np.empty(0)
        elif s_rows.min() == s_rows.max():  # the usual case: one grid, no copies
            ll = reduce(None, int(s_rows[0]))
        else:
            ll = np.empty(th.shape[0])
            for s in np.unique(s_rows):
                rows = np.flatnonzero(s_rows == s)
                ll[rows] = reduce(rows, int(s))
        bad = np.flatnonzero(np.isnan(ll))
        for s in np.unique(s_rows[bad]) if bad.size else ():
            rows = bad[s_rows[bad] == s]
            ll[rows] = reduce(rows, RETRY_FACTOR * int(s))
        ll[np.isnan(ll)] = -np.inf
        return ll

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))


def _stick_length(th4) -> np.ndarray:
    """``(alpha / (beta + gamma))^(1/n) / alpha`` per row of ``th4`` (columns alpha, beta, gamma, n);
    inf where the state has no bound or the row is not finite."""
    a, b, g, n = np.asarray(th4, dtype=float).T
    bg = b + g
    with np.errstate(all="ignore"):  # the rows outside the mask are overwritten
        length = (a / bg) ** (1.0 / n) / a
    length[~((a > 0) & (bg > 0) & (n > 0) & (length < np.inf))] = np.inf  # NaN fails the last test
    return length


def _check_excitation(excitation):
    if not isinstance(excitation, Excitation):
        raise TypeError(
            f"excitation must be an Excitation (see bayes_bw.harmonic, measured, ...), "
            f"got {type(excitation).__name__}"
        )


_SIX_BOUNDS = {
    "c": (0.0, 1.0),
    "m": (0.05, 2.0),
    "alpha": (0.01, 10.0),
    "beta": (-10.0, 10.0),
    "gamma": (-10.0, 10.0),
    "n": (0.5, 10.0),
}


class BoucWen(HysteresisModel):
    """The Bouc--Wen model, Eq. 2.

    Notes
    -----
    .. math:: \\dot z = \\alpha \\dot x - \\beta |\\dot x| |z|^{n-1} z - \\gamma \\dot x |z|^n

    Rate independent: ``dz/dx`` depends on the path of x only.
    """

    name = "bw"
    code = _kernels.BOUC_WEN
    param_names = ("alpha", "beta", "gamma", "n")
    default_bounds = {k: _SIX_BOUNDS[k] for k in param_names}
    equations = "zdot = alpha xdot - beta |xdot| |z|^(n-1) z - gamma xdot |z|^n        (Eq. 2)"


class CoupledBoucWen(HysteresisModel):
    """Bouc--Wen with the damping term inside the state, Eq. 5.

    Notes
    -----
    .. math:: z = c |\\dot x|^m \\mathrm{sgn}(\\dot x) + w,\\qquad
              \\dot w = \\alpha \\dot x - \\beta |\\dot x| |z|^{n-1} z - \\gamma \\dot x |z|^n

    Eq. 5 is the time derivative of this form: the Bouc--Wen terms see the
    total z, damping included. The state ``w`` is what :class:`Simulation`
    reports as ``z_bw``.
    """

    name = "coupled"
    code = _kernels.COUPLED
    param_names = ("c", "m", "alpha", "beta", "gamma", "n")
    default_bounds = dict(_SIX_BOUNDS)
    equations = (
        "z = c |xdot|^m sgn(xdot) + w,  wdot = alpha xdot - beta |xdot| |z|^(n-1) z - gamma xdot |z|^n"
        "        (Eq. 5)"
    )


class GeneralizedBoucWen(HysteresisModel):
    """The paper's "present model", Eq. 6a--c (the default).

    Notes
    -----
    .. math:: z = z_{BW} + z_{MD},\\qquad z_{MD} = c |\\dot x|^m \\mathrm{sgn}(\\dot x),

    .. math:: \\dot z_{BW} = \\alpha \\dot x - \\beta |\\dot x| |z_{BW}|^{n-1} z_{BW}
              - \\gamma \\dot x |z_{BW}|^n

    Eq. 6b as printed has ``z`` in the beta term; Appendix A uses ``z_BW``
    throughout, and so does bayes_bw. Eq. 6c integrates in closed form to
    ``z_MD`` above (the delta-function term vanishes for ``m > 0``).
    """

    name = "present"
    code = _kernels.PRESENT
    param_names = ("c", "m", "alpha", "beta", "gamma", "n")
    default_bounds = dict(_SIX_BOUNDS)
    equations = (
        "z = z_BW + c |xdot|^m sgn(xdot),  zdot_BW = alpha xdot - beta |xdot| |z_BW|^(n-1) z_BW"
        " - gamma xdot |z_BW|^n        (Eq. 6a-c)"
    )


#: Models by command-line name.
MODELS: dict[str, type[HysteresisModel]] = {
    "present": GeneralizedBoucWen,
    "coupled": CoupledBoucWen,
    "bw": BoucWen,
}


def get_model(model) -> HysteresisModel:
    """A model instance from an instance, a class or a name (``present``, ``coupled``, ``bw``)."""
    if isinstance(model, HysteresisModel):
        return model
    if isinstance(model, type) and issubclass(model, HysteresisModel):
        return model()
    if isinstance(model, str):
        key = model.strip().lower()
        if key in MODELS:
            return MODELS[key]()
        raise ValueError(f"unknown model {model!r}; expected one of {', '.join(MODELS)}")
    raise TypeError(f"model must be a HysteresisModel or one of {', '.join(MODELS)}, got {model!r}")


def restoring_force(x, z, k: float, k_n: float) -> np.ndarray:
    """Total restoring force of Eq. 1, ``f = k x + k_n z``."""
    k = as_float("k", k)
    k_n = as_float("k_n", k_n)
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    if x.shape != z.shape:
        raise ValueError(f"x and z must have the same shape, got {x.shape} and {z.shape}")
    return k * x + k_n * z


def z_from_force(f, x, k: float, k_n: float) -> np.ndarray:
    """Nonlinear restoring force from a measured total force, inverting Eq. 1.

    ``z = (f - k x) / k_n``; ``k_n`` must be non-zero.
    """
    k = as_float("k", k)
    k_n = as_float("k_n", k_n)
    if k_n == 0:
        raise ValueError("k_n must be non-zero, got 0.0")
    f = np.asarray(f, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.shape != f.shape:
        raise ValueError(f"f and x must have the same shape, got {f.shape} and {x.shape}")
    return (f - k * x) / k_n
