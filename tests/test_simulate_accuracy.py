"""Accuracy of the compiled simulator against a tight, independent ODE integration.

The reference integrates Eq. 2 / Eq. 5 / Eq. 6b with ``scipy.integrate.solve_ivp``
(LSODA, rtol 1e-10, atol 1e-12, max_step half a sample interval), with a
right-hand side written here from the equations (not bayes_bw's kernel) and
the analytic velocity of the input: ``x0 w cos(w t)`` for a harmonic input,
``exc.velocity(t)`` (the sweep's own analytic derivative) for a swept sine.
The reference itself is checked against DOP853 at rtol 1e-13.

Target: max |dz| <= 1e-6 over the samples, absolute, with z of order 1 (max |z|
0.5-2.1 in every case here): the Section 3.4, Table 5 and Table 6 sets at x0 up to
2 and 1-7 Hz at the default substeps (:meth:`HysteresisModel.substeps_for`).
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
from bayes_bw.excitation import MAX_STICK_STEP, MAX_SUBSTEPS, IntegrationGrid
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
# Amplitude: the substep rule of the models (Excitation.substeps_for)
# --------------------------------------------------------------------------
#: (label, theta, x0, f, phase rule alone fails). The grid x0 = 0.25-2 (step 0.25) x
#: 1-7 Hz x {Section 3.4, Table 5 (3 rows), Table 6} was measured with the present
#: model: max |dz| <= 5.4e-7 everywhere at the default substeps, 2.5e-6 at the phase
#: rule alone. These are the worst points: the two of the issue (Table 6 at x0 = 2,
#: 5 Hz; Section 3.4 at x0 = 1.5, 7 Hz), the worst of the phase rule (Section 3.4 at
#: x0 = 2, 7 Hz: 6.6e-6), the ones closest to the target under the new rule (Table 6
#: at x0 = 1.25, 5 Hz: 5.3e-7; Table 6 at 1.5, 7 Hz; Table 5 3 Hz row at 2, 7 Hz), and
#: the periodic Table 6 record of the sampler benchmark (x0 = 2, 3 Hz).
AMPLITUDE_CASES = [
    ("table6_x2_5Hz", TABLE6, 2.0, 5.0, True),
    ("canon_x1.5_7Hz", CANON, 1.5, 7.0, True),
    ("canon_x2_7Hz", CANON, 2.0, 7.0, True),
    ("table6_x1.25_5Hz", TABLE6, 1.25, 5.0, False),
    ("table6_x1.5_7Hz", TABLE6, 1.5, 7.0, True),
    ("table5_3Hz_x2_7Hz", TABLE5[3.0], 2.0, 7.0, True),
    ("table6_x2_3Hz", TABLE6, 2.0, 3.0, True),
]


@pytest.mark.parametrize("label, theta, x0, f, phase_fails", AMPLITUDE_CASES, ids=[c[0] for c in AMPLITUDE_CASES])
def test_matches_lsoda_at_large_amplitude(label, theta, x0, f, phase_fails):
    """max |z - z_LSODA| <= 1e-6 (absolute; max |z| is 1.0-2.1 here) at the default
    substeps for x0 up to 2 and 1-7 Hz (present model, Eq. 6a-c).

    Where flagged, the phase rule alone (the excitation's default_substeps, the grid
    before the amplitude entered the rule) misses the target, so the test can tell
    the two rules apart.
    """
    exc = harmonic(x0, f)
    z_ref = reference("present", theta, exc.t, harmonic_velocity(x0, f))
    assert 1.0 < np.max(np.abs(z_ref)) < 2.1
    sim = _simulate("present", theta, exc)
    err = np.max(np.abs(sim.z - z_ref))
    assert sim.finite and err <= TOL, f"{label}: max |dz| = {err:.3g}"
    phase = _simulate("present", theta, exc, substeps=exc.default_substeps())
    assert (np.max(np.abs(phase.z - z_ref)) > TOL) == phase_fails


#: Eq. 5 at large amplitude: the damping term is inside the state, and the rule, which
#: leaves it out, still meets the target except for the Table 5 3 Hz row at x0 = 2 and
#: 7 Hz (below).
COUPLED_AMPLITUDE_CASES = [("canon_x2_7Hz", CANON, 2.0, 7.0), ("table6_x2_5Hz", TABLE6, 2.0, 5.0),
                           ("table5_5Hz_x2_7Hz", TABLE5[5.0], 2.0, 7.0)]


@pytest.mark.parametrize("label, theta, x0, f", COUPLED_AMPLITUDE_CASES, ids=[c[0] for c in COUPLED_AMPLITUDE_CASES])
def test_coupled_matches_lsoda_at_large_amplitude(label, theta, x0, f):
    """Eq. 5 to 1e-6 at x0 = 2 (measured 1.8e-7, 2.0e-7, 4.2e-7; 5.0e-6, 1.5e-6, 1.0e-6
    with the phase rule alone)."""
    exc = harmonic(x0, f)
    z_ref = reference("coupled", theta, exc.t, harmonic_velocity(x0, f))
    err = np.max(np.abs(_simulate("coupled", theta, exc).z - z_ref))
    assert err <= TOL, f"coupled {label}: max |dz| = {err:.3g}"


def test_substep_rule_numbers():
    """The rule by hand: ceil(max|xdot| dt / (MAX_STICK_STEP L)), L = (alpha/(beta+gamma))^(1/n)/alpha,
    floored by the phase rule; the canonical case keeps its 2 substeps."""
    model = GeneralizedBoucWen()
    exc = harmonic(2.0, 5.0)
    c, m, a, b, g, n = TABLE6
    length = (a / (b + g)) ** (1 / n) / a
    expected = math.ceil(2.0 * 2 * math.pi * 5.0 / 200.0 / (MAX_STICK_STEP * length))
    assert expected == 5 and exc.default_substeps() == 3
    assert model.substeps_for(np.array(TABLE6), exc).tolist() == [expected]
    assert model.substeps_for(np.array(CANON), harmonic(1.0, 3.0)).tolist() == [2]
    # no bound (beta + gamma <= 0, alpha <= 0, NaN): the displacement range (4) sets the scale
    rows = np.array([[0.05, 0.6, 1.0, -0.3, 0.2, 3.0], [0.05, 0.6, -1.0, 0.8, 0.2, 3.0], [np.nan] * 6])
    by_range = max(exc.default_substeps(), math.ceil(2.0 * 2 * math.pi * 5.0 / 200.0 / (MAX_STICK_STEP * 4.0)))
    assert model.substeps_for(rows, exc).tolist() == [by_range] * 3
    # a stiff row is capped
    assert model.substeps_for(np.array([0.05, 0.6, 10.0, 9.0, 1.0, 0.5]), exc).tolist() == [MAX_SUBSTEPS]


def test_substep_rule_is_unit_free():
    """x in mm (x 1000) and z x 10: Eq. 2 maps to alpha' = alpha 10/1000, beta', gamma' x
    10^(1-n)/1000 and c' = 10 c / 1000^m; the rule picks the same substeps and z' = 10 z
    (to rounding: the same steps, every quantity scaled)."""
    kx, kz = 1000.0, 10.0
    c, m, a, b, g, n = TABLE6
    scaled = (c * kz / kx**m, m, a * kz / kx, b * kz ** (1 - n) / kx, g * kz ** (1 - n) / kx, n)
    exc, exc_mm = harmonic(2.0, 5.0), harmonic(2.0 * kx, 5.0)
    model = GeneralizedBoucWen()
    assert model.substeps_for(np.array(scaled), exc_mm).tolist() == model.substeps_for(np.array(TABLE6), exc).tolist()
    z, z_mm = _simulate("present", TABLE6, exc).z, _simulate("present", scaled, exc_mm).z
    np.testing.assert_allclose(z_mm / kz, z, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("n_rows", [5, 40])
def test_batch_rows_keep_their_own_grid(n_rows):
    """Rows needing different grids (2, 5, 9 substeps here) in one batch: each row's z is
    its own simulation at its own substeps (not the batch's largest), in one parallel
    call (40 rows: several blocks per grid)."""
    exc = harmonic(2.0, 5.0)
    base = np.array([CANON, TABLE6, TABLE5[3.0], (0.05, 0.6, 0.2, 0.8, 0.2, 3.0)])
    th = base[np.arange(n_rows) % len(base)] * (1 + 1e-3 * np.arange(n_rows))[:, None]
    model = GeneralizedBoucWen()
    s = model.substeps_for(th, exc)
    assert len(set(s.tolist())) >= 3
    z = model.simulate_batch(th, exc)
    for i in range(n_rows):
        alone = model.simulate_batch(th[i : i + 1], exc, substeps=int(s[i]))[0]
        np.testing.assert_allclose(z[i], alone, rtol=0, atol=1e-13)
        if i < len(base):
            np.testing.assert_allclose(model.simulate(dict(zip(SIX, th[i])), exc).z, alone, rtol=0, atol=1e-13)


def test_multi_grid_kernel_pure_python_agrees():
    """simulate_batch_grids.py_func (the block layout and grid slicing as plain Python,
    calling the compiled block kernel) gives the compiled call's z, and each group's rows
    equal simulate_batch on that group's grid alone."""
    exc = harmonic(1.0, 3.0, cycles=1.5)
    grids = [exc.integration_grid(s) for s in (2, 3, 5)]
    th = np.array([CANON, TABLE6, TABLE5[3.0], CANON, TABLE6, TABLE5[7.0], CANON])
    group_start = np.array([0, 3, 4, 7], dtype=np.int64)
    args = (_kernels.PRESENT, th, group_start, 0.0, np.concatenate([g.h for g in grids]),
            np.concatenate([[0], np.cumsum([g.h.size for g in grids])]).astype(np.int64),
            np.concatenate([g.v_node for g in grids]), np.concatenate([g.v_mid for g in grids]),
            np.stack([g.sample_node for g in grids]), exc.xdot, 2)
    z = _kernels.simulate_batch_grids(*args)
    np.testing.assert_allclose(_kernels.simulate_batch_grids.py_func(*args), z, rtol=0, atol=1e-13)
    for k, g in enumerate(grids):
        lo, hi = group_start[k], group_start[k + 1]
        alone = _kernels.simulate_batch(_kernels.PRESENT, th[lo:hi], 0.0, g.h, g.v_node, g.v_mid, g.sample_node,
                                        g.v_sample, 1)
        np.testing.assert_allclose(z[lo:hi], alone, rtol=0, atol=1e-13)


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


@pytest.mark.xfail(strict=True, reason="the substep rule leaves the damping term out; inside the state (Eq. 5) "
                   "c |xdot|^m reaches 0.85 at x0 = 2, 7 Hz for the Table 5 3 Hz row: 1.3e-6 at 5 substeps")
def test_coupled_table5_3hz_row_at_x2_7hz():
    theta, x0, f = TABLE5[3.0], 2.0, 7.0
    exc = harmonic(x0, f)
    err = np.max(np.abs(_simulate("coupled", theta, exc).z - reference("coupled", theta, exc.t,
                                                                        harmonic_velocity(x0, f))))
    assert err <= TOL


@pytest.mark.xfail(strict=True, reason="Eq. 5 is stiff when c |xdot|^m exceeds the Bouc-Wen bound: the explicit "
                   "RK4 step is unstable (false NaN for m = 2, error 0.04 for m = 1.5 at the default substeps)")
def test_stiff_coupled_meets_target_at_default_substeps(refs):
    theta = (0.05, 1.5, 1.0, 0.8, 0.2, 3.0)
    exc, _ = refs.cases["canonical"]
    sim = _simulate("coupled", theta, exc)
    assert np.max(np.abs(sim.z - refs.z("coupled", theta, "canonical"))) <= TOL
