"""Force-driven oscillators: the compiled simulator against a tight scipy reference."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bayes_bw.models import MODELS, OSCILLATORS, get_oscillator
from bayes_bw.models.oscillator import upsample_input

DT = 1 / 750
#: The Noël--Schoukens system in Eq. 2 notation.
TRUTH = dict(mass=2.0, damping=10.0, stiffness=5e4, alpha=5e4, beta=800.0, gamma=-1100.0, n=1.0)


def _multisine(n, seed=1, rms=50.0):
    """20 lines from 5 to 150 Hz with random phases, sampled at 750 Hz."""
    rng = np.random.default_rng(seed)
    t = DT * np.arange(n)
    lines = np.linspace(5, 150, 20)
    u = sum(np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) for f in lines)
    return rms * u / np.sqrt(len(lines) / 2)


def reference(name, p, u, dt, hold="linear"):
    """DOP853 at rtol 1e-10, sample interval by sample interval (the input's
    kinks fall on the boundaries), written from the equations independently."""
    th = dict(p)
    mass, c_l, k_l = th["mass"], th["damping"], th["stiffness"]
    a, b, g, n = th["alpha"], th["beta"], th["gamma"], th["n"]
    c, m = th.get("c", 0.0), th.get("m", 1.0)

    def rhs(s, x, k):
        y, v, w = x
        uk = u[k] if hold == "zoh" else u[k] + (u[k + 1] - u[k]) * (s - k * dt) / dt
        z = w + (c * np.sign(v) * abs(v) ** m if name != "oscillator-bw" else 0.0)
        zz = z if name == "oscillator-coupled" else w
        wdot = a * v - b * abs(v) * abs(zz) ** (n - 1) * zz - g * v * abs(zz) ** n
        return [v, (uk - c_l * v - k_l * y - z) / mass, wdot]

    x = np.zeros(3)
    ys = [0.0]
    for k in range(len(u) - 1):
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), x, method="DOP853", rtol=1e-10,
                        atol=[1e-14, 1e-12, 1e-9], args=(k,))
        x = sol.y[:, -1]
        ys.append(x[0])
    return np.array(ys)


CASES = [
    ("oscillator-bw", {}, "linear", 20),
    ("oscillator-bw", dict(beta=300.0, gamma=-100.0, n=1.4), "linear", 20),
    ("oscillator-bw", {}, "zoh", 20),
    ("oscillator-present", dict(c=20.0, m=1.5), "linear", 20),
    ("oscillator-coupled", dict(c=20.0, m=1.5), "linear", 20),
    # m < 1: c |ydot|^m is not Lipschitz at ydot = 0, so the scheme converges
    # more slowly there and needs twice the steps for the same accuracy
    ("oscillator-present", dict(c=20.0, m=0.6), "linear", 40),
    ("oscillator-coupled", dict(c=20.0, m=0.6), "linear", 40),
]


@pytest.mark.parametrize("name, extra, hold, upsample", CASES)
def test_simulator_matches_tight_scipy_reference(name, extra, hold, upsample):
    osc = get_oscillator(name)
    d = dict(TRUTH, **extra)
    p = osc.params({k: d.get(k, 0.0) for k in osc.param_names})
    u = _multisine(300)
    y_ref = reference(name, p, u, DT, hold)
    y = osc.simulate(p, u, DT, interpolation=hold, upsample=upsample).y
    # the reference itself agrees with rtol 1e-12 to < 6e-8 of max |y| (measured)
    assert np.max(np.abs(y - y_ref)) / np.max(np.abs(y_ref)) <= 1e-6


def test_fourth_order_convergence_on_the_benchmark_system():
    """Halving the step cuts the error 16-fold for a fourth-order scheme; the
    splits at sign changes are what keep it (without them the kinks of |ydot|
    and |z| make it second order: a factor 4)."""
    osc = get_oscillator("oscillator-bw")
    p = osc.params(TRUTH)
    u = _multisine(300)
    y_ref = reference("oscillator-bw", p, u, DT)
    e5 = np.max(np.abs(osc.simulate(p, u, DT, upsample=5).y - y_ref))
    e10 = np.max(np.abs(osc.simulate(p, u, DT, upsample=10).y - y_ref))
    assert e5 / e10 > 8.0


def test_batch_rows_equal_single_simulations():
    osc = get_oscillator("oscillator-present")
    base = dict(TRUTH, c=20.0, m=1.2)
    rows = np.array([[base[k] * s for k in osc.param_names] for s in (1.0, 0.9, 1.1)])
    u = _multisine(200)
    y = osc.simulate_batch(rows, u, DT, upsample=5)
    for i, r in enumerate(rows):
        np.testing.assert_array_equal(y[i], osc.simulate(r, u, DT, upsample=5).y)


def test_fourier_interpolation_is_exact_for_a_periodic_multisine():
    n = 256
    t = DT * np.arange(n)
    f0 = 1 / (n * DT)
    u = np.sin(2 * np.pi * 7 * f0 * t + 0.3) + 0.5 * np.cos(2 * np.pi * 40 * f0 * t)
    fine, _ = upsample_input(u, 4, "fourier")
    tf = DT / 4 * np.arange(fine.size)
    exact = np.sin(2 * np.pi * 7 * f0 * tf + 0.3) + 0.5 * np.cos(2 * np.pi * 40 * f0 * tf)
    np.testing.assert_allclose(fine, exact, atol=1e-12)


def test_blow_up_gives_nan_not_exception():
    osc = get_oscillator("oscillator-bw")
    row = [TRUTH[k] for k in osc.param_names]
    row[osc.param_names.index("stiffness")] = -1e9  # unstable linear part
    y = osc.simulate_batch([row], _multisine(200), DT, upsample=2)
    assert np.isnan(y[0, -1]) and np.isfinite(y[0, 0])


def test_names_validation_and_registry():
    assert set(OSCILLATORS) == {"oscillator-bw", "oscillator-present", "oscillator-coupled"}
    assert not set(OSCILLATORS) & set(MODELS)  # the displacement-driven names are untouched
    osc = get_oscillator("oscillator-coupled")
    assert osc.param_names == ("mass", "damping", "stiffness", "c", "m", "alpha", "beta", "gamma", "n")
    with pytest.raises(ValueError, match="mass must be > 0"):
        get_oscillator("oscillator-bw").params(dict(TRUTH, mass=0.0))
    with pytest.raises(ValueError, match="unknown oscillator model 'bw'"):
        get_oscillator("bw")
    with pytest.raises(ValueError, match="interpolation must be one of"):
        get_oscillator("oscillator-bw").simulate(TRUTH, _multisine(20), DT, interpolation="cubic")
    with pytest.raises(ValueError, match=r"thetas must have shape \(P, 7\)"):
        get_oscillator("oscillator-bw").simulate_batch(np.zeros((2, 9)), _multisine(20), DT)


@pytest.mark.parametrize("name", sorted(OSCILLATORS))
def test_pure_python_kernel_agrees(name):
    """The .py_func versions of the kernel give the compiled y: the compiled
    code is the readable loop. Short record (40 samples) for the Python loop."""
    from bayes_bw.models import _kernels
    from bayes_bw.models import _oscillator_kernels as ok

    osc = get_oscillator(name)
    d = dict(TRUTH, c=20.0, m=1.5)
    th = osc.kernel_theta([[d[k] for k in osc.param_names]])
    u = _multisine(40)
    args = (osc.code, th, u, DT, 4, 1, ok.HOLD_LINEAR, 0.0, 0.0, 0.0)
    y_c = ok.simulate_batch(*args)
    mp = pytest.MonkeyPatch()
    try:
        for fn in ("_signed_power", "_bw", "_rhs", "_input", "_rk4", "_events", "_argument", "_hermite_root",
                   "_step", "_simulate_row"):
            mp.setattr(ok, fn, getattr(ok, fn).py_func)
        mp.setattr(ok, "_power", _kernels._power.py_func)
        y_p = ok.simulate_batch.py_func(*args)
    finally:
        mp.undo()
    assert np.max(np.abs(y_p - y_c)) <= 1e-12 * np.max(np.abs(y_c))
    assert np.max(np.abs(y_c)) > 1e-5
