"""Accuracy of the compiled simulator against a tight, independent ODE integration.

The reference integrates Eq. 2 / Eq. 5 / Eq. 6b with ``scipy.integrate.solve_ivp``
(LSODA, rtol 1e-10, atol 1e-12, max_step half a sample interval), with a
right-hand side written here from the equations (not bayes_bw's kernel) and
the analytic velocity of the input: ``x0 w cos(w t)`` for a harmonic input,
``exc.velocity(t)`` (the sweep's own analytic derivative) for a swept sine.
The reference itself is checked against DOP853 at rtol 1e-13.

Target (issue "What it must show"): max |dz| <= 1e-6 over the samples.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bayes_bw import (
    CANONICAL_TRUTH,
    BoucWen,
    CoupledBoucWen,
    GeneralizedBoucWen,
    harmonic,
    swept_sine,
)
from bayes_bw.excitation import IntegrationGrid
from bayes_bw.models import _kernels

TOL = 1e-6

TABLE5 = {
    3.0: (0.0240, 0.7973, 0.8300, 0.1265, -0.0352, 5.1540),
    5.0: (0.0117, 0.8973, 0.7994, 0.0992, -0.0201, 4.8739),
    7.0: (0.0083, 0.9165, 0.7907, 0.1166, -0.0265, 4.5509),
}
TABLE6 = (0.0055, 0.7700, 0.9614, 1.1226, -0.6724, 2.8639)
CANON = tuple(CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n"))
SIX = ("c", "m", "alpha", "beta", "gamma", "n")


# --------------------------------------------------------------------------
# The independent reference
# --------------------------------------------------------------------------
def _damping(v, c, m):
    """c |v|^m sgn(v) (Eq. 3)."""
    if v == 0.0:
        return 0.0
    return math.copysign(c * abs(v) ** m, v)


def _bouc_wen_rate(v, z, alpha, beta, gamma, n):
    """Eq. 2 with |z|^(n-1) z written as sgn(z) |z|^n (finite at z = 0 for n < 1)."""
    zn = abs(z) ** n
    return alpha * v - beta * abs(v) * math.copysign(zn, z) - gamma * v * zn


def reference(model: str, theta, t, velocity, z0=0.0):
    """z at the times ``t`` from LSODA; ``theta`` = (c, m, alpha, beta, gamma, n).

    ``model``: "present" (Eq. 6a-c: z = w + c|v|^m sgn v, w from Eq. 2 in w),
    "coupled" (Eq. 5: the same w, but the Eq. 2 terms see the total z) or "bw"
    (Eq. 2, c ignored).
    """
    c, m, alpha, beta, gamma, n = theta
    if model == "coupled":
        def rhs(tt, y):
            v = velocity(tt)
            return [_bouc_wen_rate(v, y[0] + _damping(v, c, m), alpha, beta, gamma, n)]
    else:
        def rhs(tt, y):
            return [_bouc_wen_rate(velocity(tt), y[0], alpha, beta, gamma, n)]
    dt = t[1] - t[0]
    sol = solve_ivp(rhs, (t[0], t[-1]), [z0], method="LSODA", t_eval=t, rtol=1e-10, atol=1e-12,
                    max_step=dt / 2)
    assert sol.success, sol.message
    w = sol.y[0]
    if model == "bw":
        return w
    return w + np.array([_damping(velocity(tt), c, m) for tt in t])


def harmonic_velocity(amplitude, frequency):
    w = 2 * math.pi * frequency
    return lambda tt: amplitude * w * math.cos(w * tt)


def _cases():
    """name -> (excitation, scalar velocity function)."""
    cases = {"canonical": (harmonic(1.0, 3.0), harmonic_velocity(1.0, 3.0))}
    for f in TABLE5:
        cases[f"harmonic_{f:g}Hz"] = (harmonic(1.0, f), harmonic_velocity(1.0, f))
    for law in ("linear", "log"):
        exc = swept_sine(1.0, 10.0, 20.0, sweep=law)
        cases[f"sweep_{law}"] = (exc, lambda tt, e=exc: float(e.velocity(tt)))
    return cases


class ReferenceCache:
    """LSODA references computed once per module (they dominate the file's runtime)."""

    def __init__(self):
        self.cases = _cases()
        self._z = {}

    def z(self, model, theta, case, z0=0.0):
        key = (model, tuple(theta), case, z0)
        if key not in self._z:
            exc, vel = self.cases[case]
            self._z[key] = reference(model, theta, exc.t, vel, z0=z0)
        return self._z[key]


@pytest.fixture(scope="module")
def refs():
    return ReferenceCache()


MODELS = {"present": GeneralizedBoucWen(), "coupled": CoupledBoucWen()}


def _simulate(model_name, theta, exc, **kw):
    model = MODELS[model_name]
    return model.simulate(dict(zip(SIX, theta)), exc, **kw)


def test_reference_is_itself_accurate(refs):
    """LSODA at rtol 1e-10 agrees with DOP853 at rtol 1e-13 to 1e-8 (100x below the target).

    Guards the reference: if the kinks of |xdot| at reversals fooled the
    adaptive step control, the two methods would disagree.
    """
    exc, vel = refs.cases["canonical"]
    c, m, alpha, beta, gamma, n = CANON

    def rhs(tt, y):
        v = vel(tt)
        return [_bouc_wen_rate(v, y[0] + _damping(v, c, m), alpha, beta, gamma, n)]

    sol = solve_ivp(rhs, (exc.t[0], exc.t[-1]), [0.0], method="DOP853", t_eval=exc.t, rtol=1e-13, atol=1e-14)
    z_dop = sol.y[0] + np.array([_damping(vel(tt), c, m) for tt in exc.t])
    assert np.max(np.abs(z_dop - refs.z("coupled", CANON, "canonical"))) < 1e-8


# --------------------------------------------------------------------------
# The accuracy target
# --------------------------------------------------------------------------
ACCURACY_CASES = (
    [("canonical", "canonical", CANON)]
    + [(f"table5_{f:g}Hz", f"harmonic_{f:g}Hz", th) for f, th in TABLE5.items()]
    + [("table6_3Hz", "harmonic_3Hz", TABLE6), ("table6_sweep_linear", "sweep_linear", TABLE6),
       ("table6_sweep_log", "sweep_log", TABLE6)]
)


@pytest.mark.parametrize("model_name", ["present", "coupled"])
@pytest.mark.parametrize("label, case, theta", ACCURACY_CASES, ids=[c[0] for c in ACCURACY_CASES])
def test_matches_lsoda(refs, model_name, label, case, theta):
    """max |z - z_LSODA| <= 1e-6 at the default substeps (Eq. 6a-c and Eq. 5)."""
    exc, _ = refs.cases[case]
    sim = _simulate(model_name, theta, exc)
    z_ref = refs.z(model_name, theta, case)
    err = np.max(np.abs(sim.z - z_ref))
    assert sim.finite
    assert err <= TOL, f"{model_name} {label}: max |dz| = {err:.3g}"
    # the comparison is not vacuous: z is of order 1
    assert np.max(np.abs(z_ref)) > 0.5


@pytest.mark.parametrize("case, theta", [("canonical", CANON), ("harmonic_7Hz", TABLE5[7.0]),
                                         ("sweep_linear", TABLE6)])
def test_bouc_wen_matches_lsoda(refs, case, theta):
    """Eq. 2 alone (c, m dropped) to 1e-6."""
    exc, _ = refs.cases[case]
    sim = BoucWen().simulate(dict(zip(SIX[2:], theta[2:])), exc)
    err = np.max(np.abs(sim.z - refs.z("bw", theta, case)))
    assert err <= TOL, f"bw {case}: max |dz| = {err:.3g}"
    assert np.all(sim.z_md == 0.0)


@pytest.mark.parametrize("model_name, z0", [("present", 0.5), ("coupled", -0.3)])
def test_initial_state_honoured(refs, model_name, z0):
    """z0 is the Bouc--Wen state at t[0]: the whole trajectory matches LSODA started there.

    Catches a kernel that ignores z0 or adds it to the output instead of the state.
    """
    exc, _ = refs.cases["canonical"]
    sim = _simulate(model_name, CANON, exc, z0=z0)
    assert sim.z_bw[0] == z0
    assert np.max(np.abs(sim.z - refs.z(model_name, CANON, "canonical", z0=z0))) <= TOL
    # and it matters: the start differs from the z0 = 0 run by about |z0|
    base = _simulate(model_name, CANON, exc)
    assert abs((sim.z - base.z)[0] - z0) < 1e-12
    z_batch = MODELS[model_name].simulate_batch(np.array([CANON]), exc, z0=z0)
    np.testing.assert_allclose(z_batch[0], sim.z, rtol=0, atol=1e-13)


# --------------------------------------------------------------------------
# Convergence order of the Runge--Kutta grid
# --------------------------------------------------------------------------
def _orders(model, params, exc, substeps=(1, 2, 4, 8)):
    """Observed orders log2(d_s / d_2s), d_s = max |z_s - z_2s| (self-convergence)."""
    zs = [model.simulate(params, exc, substeps=s).z for s in substeps]
    d = [np.max(np.abs(a - b)) for a, b in zip(zs[:-1], zs[1:])]
    return np.log2(np.array(d[:-1]) / np.array(d[1:])), d


#: 2.7 Hz puts the velocity reversals at generic positions inside the sample
#: intervals. At 3 Hz a third of them fall on sample times and the others at
#: 1/3 and 2/3 of an interval, and the errors of the unsplit steps nearly
#: cancel (measured: unsplit and split grids within 1 % of each other at 1-16
#: substeps), so the canonical input alone cannot show whether the grid is split.
GENERIC = harmonic(1.0, 2.7)


@pytest.mark.parametrize(
    "model, params",
    [
        (GeneralizedBoucWen(), CANONICAL_TRUTH),
        (BoucWen(), {k: CANONICAL_TRUTH[k] for k in ("alpha", "beta", "gamma", "n")}),
        # m = 1: |xdot|^m is Lipschitz, so Eq. 5 keeps the fourth order too
        (CoupledBoucWen(), {**CANONICAL_TRUTH, "m": 1.0}),
    ],
    ids=["present", "bw", "coupled_m1"],
)
@pytest.mark.parametrize("exc", [harmonic(1.0, 3.0), GENERIC], ids=["3Hz", "2.7Hz"])
def test_fourth_order_convergence(model, params, exc):
    """Doubling substeps divides the error by ~16 (measured orders 4.00-4.14).

    A step straddling a velocity reversal (no split), or a velocity linear
    between nodes instead of the value at the midpoint, makes the scheme
    second order (ratio ~4): the window [3.6, 4.4] rejects both (see the
    negative control below).
    """
    orders, d = _orders(model, params, exc)
    assert np.all((orders > 3.6) & (orders < 4.4)), (orders, d)


def _unsplit_z(exc, theta, s, code=_kernels.PRESENT):
    """The kernel on a grid of s steps per sample that ignores the reversals."""
    t = exc.t
    fine = np.linspace(t[0], t[-1], (t.size - 1) * s + 1)
    h = np.diff(fine)
    grid = IntegrationGrid(h=h, v_node=exc.velocity(fine), v_mid=exc.velocity(fine[:-1] + h / 2),
                           sample_node=np.arange(0, fine.size, s, dtype=np.int64), v_sample=exc.xdot,
                           substeps=s, n_reversals=0)
    z, _ = _kernels.simulate_components(code, theta, 0.0, grid.h, grid.v_node, grid.v_mid,
                                        grid.sample_node, grid.v_sample)
    return z


def test_unsplit_grid_loses_the_fourth_order():
    """Negative control: the order measurement of the test above, on a grid that does
    not split at the reversals, gives ~2 (measured 1.77-1.95) at 2.7 Hz, so the test can
    tell; and the split grid is > 100x more accurate there at 2 substeps."""
    theta = np.array(CANON)
    zs = [_unsplit_z(GENERIC, theta, s) for s in (2, 4, 8)]
    order = math.log2(np.max(np.abs(zs[0] - zs[1])) / np.max(np.abs(zs[1] - zs[2])))
    assert 1.5 < order < 2.6
    fine = GeneralizedBoucWen().simulate(CANONICAL_TRUTH, GENERIC, substeps=32).z
    split = GeneralizedBoucWen().simulate(CANONICAL_TRUTH, GENERIC, substeps=2).z
    assert np.max(np.abs(zs[0] - fine)) > 100 * np.max(np.abs(split - fine))


# --------------------------------------------------------------------------
# Known gaps of the fixed-step scheme (strict: they fail loudly once fixed)
# --------------------------------------------------------------------------
@pytest.mark.xfail(strict=True, reason="|z|^n is not smooth at the zero crossings of z for n < 3 and the grid "
                   "splits only at velocity reversals: n = 1 converges at order ~2.5, error 1.3e-5 at the "
                   "default substeps")
def test_n1_meets_target_at_default_substeps(refs):
    theta = (0.05, 0.6, 1.0, 0.8, 0.2, 1.0)
    exc, _ = refs.cases["canonical"]
    err = np.max(np.abs(_simulate("present", theta, exc).z - refs.z("present", theta, "canonical")))
    assert err <= TOL


@pytest.mark.xfail(strict=True, reason="Eq. 5 is stiff when c |xdot|^m exceeds the Bouc-Wen bound: the explicit "
                   "RK4 step is unstable (false NaN for m = 2, error 0.04 for m = 1.5 at the default substeps)")
def test_stiff_coupled_meets_target_at_default_substeps(refs):
    theta = (0.05, 1.5, 1.0, 0.8, 0.2, 3.0)
    exc, _ = refs.cases["canonical"]
    sim = _simulate("coupled", theta, exc)
    assert np.max(np.abs(sim.z - refs.z("coupled", theta, "canonical"))) <= TOL
