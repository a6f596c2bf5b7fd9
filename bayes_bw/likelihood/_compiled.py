"""The sampler's log-density of a conditional likelihood in sampling coordinates, as one compiled call.

:class:`~bayes_bw.likelihood.coordinates.SampledTarget` evaluates, per row of
sampling coordinates ``u``, the map to the paper's parameters, the
log-Jacobian, the prior (bounds that may follow the record's units, the named
constraints), the noise model's kernel arguments, the substep rule
(:meth:`~bayes_bw.excitation.Excitation.substeps_for` of the stick length)
and the simulation with its Gaussian log-likelihood. In Python those are some
forty numpy calls per half-step, more time than the simulation of 16 rows
takes; here everything but the simulation is one compiled call
(:func:`prepare`), and the simulation is the kernel's
(:func:`bayes_bw.models._kernels.loglik_batch`), called as
:meth:`~bayes_bw.models.HysteresisModel.loglik_batch` calls it.

The Python implementations (:class:`~bayes_bw.likelihood.coordinates.Coordinates`,
:class:`~bayes_bw.likelihood.base.Prior`, :class:`~bayes_bw.likelihood.LogDensity`,
:meth:`~bayes_bw.models.HysteresisModel.loglik_batch`) stay the reference:
the arithmetic here is theirs, operation by operation and in their order, so
the results agree to the rounding of ``exp``, ``log`` and ``pow`` (numpy's
vectorized versions and the C library's differ in the last bit for a few per
cent of arguments). :func:`compiled_density` builds the compiled path only
for the cases it reproduces (a :class:`~bayes_bw.likelihood.LogPosterior` of a
Bouc--Wen model with the named constraints and the bundled noise models);
every other target keeps the Python path.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..excitation import MAX_STICK_STEP, MAX_SUBSTEPS
from ..models import _kernels

__all__ = ["CompiledDensity", "compiled_density", "prepare", "density_one_grid"]

_IDENTITY, _LINEAR, _LOG = 0, 1, 2
_KINDS = {"identity": _IDENTITY, "linear": _LINEAR, "log": _LOG}

#: The kernel's parameter order; a model without c and m gets ``c = 0, m = 1`` (as ``loglik_batch`` pads them).
_KERNEL_NAMES = ("c", "m", "alpha", "beta", "gamma", "n")
_KERNEL_FILL = (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_sum(vals, n):
    """numpy's ``add.reduce`` of ``n`` values along a row: the first, plus the sum of the rest in order."""
    if n == 0:
        return 0.0
    rest = 0.0
    for i in range(1, n):
        rest += vals[i]
    return vals[0] + rest if n > 1 else vals[0]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def prepare(u, kind, tconst, tslope, tpartner, lo, hi, is_log, log_const, sconst, sslope, spartner, scaled,
            any_scaled, con_alpha, con_beta, con_gamma, kcols, kfill, eps_col, eps_fixed, sigma_col, x_range,
            inc_factor, s_floor, s_max):
    """Everything of the log-density of rows ``u`` (W, ndim) but the simulation.

    Returns ``(prior, jac, thk, pars, s, info)``: the log prior of ``theta(u)``
    (``-inf`` outside the support), the log-Jacobian, the kernel's parameters
    (W, 6), the noise arguments (W, 2), the substeps of each row, and
    ``(rows inside the support, min and max of their substeps)``. The
    arguments are the arrays :class:`CompiledDensity` builds from the
    coordinates, the prior, the model, the noise model and the excitation.
    """
    w, nd = u.shape
    prior = np.empty(w)
    jac = np.empty(w)
    thk = np.empty((w, 6))
    pars = np.zeros((w, 2))
    s = np.empty(w, dtype=np.int64)
    info = np.zeros(3, dtype=np.int64)  # rows inside the support, min and max of their substeps
    info[1], info[2] = s_max + 1, -1
    th = np.empty(nd)
    logf = np.empty(nd)
    logs = np.empty(nd)
    for r in range(w):
        # Coordinates.from_sampling and log_jacobian (the partners are untransformed: u's columns)
        acc = 0.0
        for i in range(nd):
            k = kind[i]
            if k == 0:
                th[i] = u[r, i]
                continue
            f = tconst[i] + tslope[i] * u[r, tpartner[i]] if tpartner[i] >= 0 else tconst[i]
            if k == 1:
                th[i] = u[r, i] * math.exp(f)
                acc = acc + f
            else:
                th[i] = math.exp(u[r, i] + f)
                acc = acc + (u[r, i] + f)
        jac[r] = acc
        # Prior.__call__: theta / f inside the boxes, the constraints, the densities
        ok = True
        nlog = 0
        for i in range(nd):
            red = th[i]
            if any_scaled:
                if scaled[i]:
                    logf[i] = sconst[i] + sslope[i] * th[spartner[i]] if spartner[i] >= 0 else sconst[i] + 0.0
                else:
                    logf[i] = 0.0
                red = th[i] * math.exp(-logf[i])
            if not (red >= lo[i] and red <= hi[i]):
                ok = False
            if is_log[i]:
                logs[nlog] = math.log(abs(red))
                nlog += 1
        if ok and con_alpha >= 0 and not th[con_alpha] > 0:
            ok = False
        if ok and con_beta >= 0 and not th[con_beta] + th[con_gamma] > 0:
            ok = False
        lp = log_const - _row_sum(logs, nlog)
        if any_scaled:
            lp -= _row_sum(logf, nd)
        prior[r] = lp if ok and math.isfinite(lp) else -np.inf
        # the kernel's parameters and noise arguments (LogPosterior.split, NoiseModel.kernel_args)
        for j in range(6):
            thk[r, j] = th[kcols[j]] if kcols[j] >= 0 else kfill[j]
        if eps_col >= 0:
            pars[r, 0] = th[eps_col]
        elif eps_col == -2:
            pars[r, 0] = eps_fixed
        if sigma_col >= 0:
            pars[r, 1] = th[sigma_col]
        # the substep rule: Excitation.substeps_for of the stick length (hysteresis._stick_length)
        a, bg, n = thk[r, 2], thk[r, 3] + thk[r, 4], thk[r, 5]
        length = (a / bg) ** (1.0 / n) / a
        if not (a > 0 and bg > 0 and n > 0 and length < np.inf):
            length = np.inf
        if not inc_factor > 0:
            s[r] = s_floor
            continue
        scale = min(length, x_range) * inc_factor
        need = 1.0 / scale if scale != 0.0 else np.inf
        if need < 0:
            need = float(s_max)
        need = np.ceil(need)
        s[r] = int(min(max(need, float(s_floor)), float(s_max)))
    for r in range(w):
        if prior[r] > -np.inf:
            info[0] += 1
            info[1] = min(info[1], s[r])
            info[2] = max(info[2], s[r])
    return prior, jac, thk, pars, s, info


@numba.njit(cache=True, nogil=True, error_model="numpy")
def finish(prior, ll, jac, retry):
    """``(prior + ll) + jac`` row by row, ``-inf`` for what is not finite (LogDensity's and SampledTarget's
    rule, in their order): ``(lp, True)``; ``(unfinished, False)`` when ``retry`` and a row blew up (NaN, to be
    retried on a finer grid)."""
    w = prior.shape[0]
    lp = np.empty(w)
    for r in range(w):
        if retry and np.isnan(ll[r]):
            return lp, False
        v = prior[r] + ll[r]
        if not math.isfinite(v):
            v = -np.inf
        v = v + jac[r]
        lp[r] = v if math.isfinite(v) else -np.inf
    return lp, True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def density_one_grid(u, args, code, z0, h, v_node, v_mid, sample_node, v_sample, noise_code, floor, z_obs, first,
                     grid_s, fixed, nthreads, parallel, out):
    """:meth:`CompiledDensity.__call__` of rows ``u`` in its usual case, callable from compiled code.

    ``args`` is :class:`CompiledDensity`'s tuple of :func:`prepare`'s
    arguments, the grid (``h`` ... ``v_sample``) that of ``grid_s`` substeps
    (``fixed``: the target's fixed substeps, ``grid_s`` then equal to them).
    The log-density goes to ``out`` and the return is 0 when every row is in
    the support, needs the grid's substeps and did not blow up: the same
    calls in the same order as the Python path (:func:`prepare`, the kernel
    -- its parallel region with ``parallel``, else its blocks on the calling
    thread: the rows' values do not depend on the block they run in -- and
    :func:`finish`), so the same numbers bit for bit.
    Otherwise nothing is written and the return is the substeps every row
    needs (all in the support, one grid) or -1: the caller takes the Python
    path (:meth:`CompiledDensity.__call__`) for these rows.
    """
    prior, jac, thk, pars, s, info = prepare(u, *args)
    w = u.shape[0]
    if info[0] != w:
        return -1
    if not fixed and not (info[1] == info[2] and info[1] == grid_s):
        return info[1] if info[1] == info[2] else -1
    if parallel:  # the kernel's parallel region, as the Python path calls it
        ll = _kernels.loglik_batch(code, thk, z0, h, v_node, v_mid, sample_node, v_sample, noise_code, pars, floor,
                                   z_obs, first, nthreads)
    else:  # its blocks on the calling thread
        ll = np.empty(w)
        rows = _kernels._block_rows(w, nthreads)
        for lo in range(0, w, rows):
            _kernels._loglik_block(code, thk, lo, min(rows, w - lo), z0, h, v_node, v_mid, sample_node, v_sample,
                                   noise_code, pars, floor, z_obs, first, ll)
    lp, done = finish(prior, ll, jac, not fixed)
    if not done:
        return -1
    for r in range(w):
        out[r] = lp[r]
    return 0


class CompiledDensity:
    """The log-density of a :class:`~bayes_bw.likelihood.coordinates.SampledTarget` in one compiled call
    plus the kernel (see the module notes); built by :func:`compiled_density`."""

    def __init__(self, target, coordinates):
        from ..models.hysteresis import RETRY_FACTOR

        prior, model, exc, noise = target.prior, target.model, target.excitation, target.noise
        names = tuple(target.names)
        idx = {p: i for i, p in enumerate(names)}
        tr = coordinates.transforms
        self._retry = RETRY_FACTOR
        self._target = target
        ncol = len(names)
        kcols = np.array([idx.get(p, -1) for p in _KERNEL_NAMES], dtype=np.int64)
        eps_col = idx["eps"] if "eps" in noise.param_names and "eps" in idx else (
            -2 if "eps" in noise.param_names else -1)
        code, _, floor = noise.kernel_args(np.ones((1, len(noise.param_names))))
        is_scaled = np.array([p in prior.scaled for p in names])
        sc = [prior.scaled.get(p, (0.0, 0.0, None)) for p in names]
        cons = set(prior.constraints)
        self._args = (
            np.array([_KINDS[t.kind] for t in tr], dtype=np.int64),
            np.array([float(t.const) for t in tr]),
            np.array([float(t.slope) for t in tr]),
            np.array([idx[t.partner] if t.partner is not None else -1 for t in tr], dtype=np.int64),
            np.array(prior._lo, dtype=float), np.array(prior._hi, dtype=float), np.array(prior._is_log, dtype=bool),
            float(prior._log_const),
            np.array([float(c[0]) for c in sc]), np.array([float(c[1]) for c in sc]),
            np.array([idx[c[2]] if c[2] is not None else -1 for c in sc], dtype=np.int64),
            is_scaled, bool(is_scaled.any()),
            idx["alpha"] if "alpha>0" in cons else -1,
            idx["beta"] if "beta+gamma>0" in cons else -1,
            idx["gamma"] if "beta+gamma>0" in cons else -1,
            kcols, np.array([_KERNEL_FILL[j] if kcols[j] < 0 else 0.0 for j in range(6)]),
            int(eps_col), float(prior.eps_fixed) if prior.eps_fixed is not None else 0.0,
            idx["sigma"] if "sigma" in noise.param_names else -1,
            float(exc._x_range),
            float(MAX_STICK_STEP / exc._max_increment) if exc._max_increment > 0 else 0.0,
            int(exc.default_substeps()), int(MAX_SUBSTEPS),
        )
        self._code = int(model.code)
        self._noise = (int(code), float(floor))
        self._z0, self._first = float(target.z0), int(target.first)
        self._z = np.ascontiguousarray(target.z, dtype=float)
        self._substeps = None if target.substeps is None else int(target.substeps)
        self._exc = exc
        self._grids = {}
        self.ndim = ncol

    def _kernel(self, th, pars, s):
        g = self._grids.get(s)
        if g is None:
            g = self._grids[s] = self._exc.integration_grid(s)
        code, floor = self._noise
        # looked up on the module at every call, as HysteresisModel.loglik_batch does
        return _kernels.loglik_batch(self._code, th, self._z0, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample,
                                     code, pars, floor, self._z, self._first, numba.get_num_threads())

    def one_grid_args(self, s: int, parallel: bool = True) -> tuple:
        """The arguments of :func:`density_one_grid` between ``u`` and ``out``, on the grid of ``s`` substeps
        (the target's fixed substeps when it has them); ``parallel``: the kernel's parallel region."""
        if self._substeps is not None:
            s = self._substeps
        g = self._grids.get(s)
        if g is None:
            g = self._grids[s] = self._exc.integration_grid(s)
        code, floor = self._noise
        return (self._args, self._code, self._z0, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample, code, floor,
                self._z, self._first, int(s), self._substeps is not None, numba.get_num_threads(), bool(parallel))

    def substeps_of(self, u: np.ndarray) -> int:
        """The substeps every row of ``u`` needs, when they need the same and lie in the support; else the
        excitation's default."""
        if self._substeps is not None:
            return self._substeps
        info = prepare(np.ascontiguousarray(u, dtype=float), *self._args)[5]
        return int(info[1]) if info[0] == u.shape[0] and info[1] == info[2] else int(self._args[-2])

    def loglik(self, th, pars, s_rows) -> np.ndarray:
        """:meth:`~bayes_bw.models.HysteresisModel.loglik_batch` with the substeps already computed."""
        if self._substeps is not None:
            ll = self._kernel(th, pars, self._substeps)
            ll[np.isnan(ll)] = -np.inf
            return ll
        if s_rows.min() == s_rows.max():
            ll = self._kernel(th, pars, int(s_rows[0]))
        else:
            ll = np.empty(th.shape[0])
            for s in np.unique(s_rows):
                rows = np.flatnonzero(s_rows == s)
                ll[rows] = self._kernel(np.ascontiguousarray(th[rows]), np.ascontiguousarray(pars[rows]), int(s))
        bad = np.flatnonzero(np.isnan(ll))
        for s in np.unique(s_rows[bad]) if bad.size else ():
            rows = bad[s_rows[bad] == s]
            ll[rows] = self._kernel(np.ascontiguousarray(th[rows]), np.ascontiguousarray(pars[rows]),
                                    self._retry * int(s))
        ll[np.isnan(ll)] = -np.inf
        return ll

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """Log-density of rows ``u`` (W, ndim), C-contiguous float64; ``-inf`` never NaN."""
        if u.shape[0] == 0:
            return np.empty(0)
        lp, jac, thk, pars, s, info = prepare(u, *self._args)
        fixed = self._substeps
        if info[0] == lp.shape[0] and (fixed is not None or info[1] == info[2]):  # the usual case: one grid
            out, done = finish(lp, self._kernel(thk, pars, int(info[1]) if fixed is None else fixed), jac,
                               fixed is None)
            if done:
                return out
        ok = np.isfinite(lp)
        if ok.all():
            lp = lp + self.loglik(thk, pars, s)
        elif ok.any():
            lp[ok] = lp[ok] + self.loglik(thk[ok], pars[ok], s[ok])
        lp[~np.isfinite(lp)] = -np.inf
        lp = lp + jac
        lp[~np.isfinite(lp)] = -np.inf
        return lp


def _methods():
    from .base import Prior
    from .conditional import LogPosterior

    return Prior.__call__, LogPosterior.log_likelihood, LogPosterior._add_log_likelihood


_PRIOR_CALL, _LOGLIK, _ADD_LOGLIK = _methods()


def compiled_density(target, coordinates) -> CompiledDensity | None:
    """The compiled log-density of ``target`` in ``coordinates``, or None where only the Python path applies.

    It applies to a :class:`~bayes_bw.likelihood.LogPosterior` (exactly that
    class) of a Bouc--Wen model of :mod:`bayes_bw.models` whose prior has only
    named constraints, with an Eq. 15, additive or mixed noise model, in
    :class:`~bayes_bw.likelihood.coordinates.Coordinates`.
    """
    from ..excitation import Excitation
    from ..models.hysteresis import BoucWen, CoupledBoucWen, GeneralizedBoucWen, HysteresisModel
    from .base import CONSTRAINTS, Prior
    from .conditional import LogPosterior
    from .coordinates import Coordinates
    from .noise import AdditiveNoise, Eq15Noise, MixedNoise

    if type(target) is not LogPosterior or type(coordinates) is not Coordinates or type(target.prior) is not Prior:
        return None
    from .base import LogDensity

    # the methods reproduced here, as defined (a replaced one, e.g. an instrumented call, keeps the Python path)
    if LogPosterior.__call__ is not LogDensity.__call__ or type(prior := target.prior).__call__ is not _PRIOR_CALL \
            or LogPosterior.log_likelihood is not _LOGLIK or LogPosterior._add_log_likelihood is not _ADD_LOGLIK:
        return None
    model = target.model
    if type(model) not in (BoucWen, CoupledBoucWen, GeneralizedBoucWen) \
            or type(model).loglik_batch is not HysteresisModel.loglik_batch:
        return None
    if type(target.excitation).substeps_for is not Excitation.substeps_for \
            or type(target.excitation).integration_grid is not Excitation.integration_grid:
        return None
    if type(target.noise) not in (Eq15Noise, AdditiveNoise, MixedNoise):
        return None
    if not all(isinstance(c, str) and c in CONSTRAINTS for c in prior.constraints):
        return None
    if tuple(prior.names) != tuple(target.names) or tuple(coordinates.params) != tuple(target.names):
        return None
    return CompiledDensity(target, coordinates)

