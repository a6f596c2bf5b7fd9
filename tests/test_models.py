"""Models (Eqs. 2, 5, 6a-c), their parameters, and properties of the simulator.

Every property test says which kernel bug it catches.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from bayes_bw import (
    CANONICAL_TRUTH,
    BoucWen,
    CoupledBoucWen,
    GeneralizedBoucWen,
    Parameters,
    get_model,
    harmonic,
    rail_unevenness,
    restoring_force,
    swept_sine,
    z_from_force,
)
from bayes_bw.models import MODELS, RETRY_FACTOR, _kernels

SIX = ("c", "m", "alpha", "beta", "gamma", "n")
BW4 = ("alpha", "beta", "gamma", "n")
TABLE5_3HZ = dict(zip(SIX, (0.0240, 0.7973, 0.8300, 0.1265, -0.0352, 5.1540)))
TABLE6 = dict(zip(SIX, (0.0055, 0.7700, 0.9614, 1.1226, -0.6724, 2.8639)))
BW_TRUTH = {k: CANONICAL_TRUTH[k] for k in BW4}


@pytest.fixture(scope="module")
def canonical():
    return harmonic(1.0, 3.0)


# --------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------
class TestParameters:
    def test_order_and_values(self):
        p = GeneralizedBoucWen().params(**CANONICAL_TRUTH)
        assert p.names == SIX
        assert list(p) == list(SIX)
        assert len(p) == 6
        assert p["beta"] == 0.8
        np.testing.assert_array_equal(p.to_array(), [0.05, 0.6, 1.0, 0.8, 0.2, 3.0])

    def test_array_round_trip(self):
        rng = np.random.default_rng(3)
        arr = np.abs(rng.normal(size=6)) + 0.1
        p = Parameters(SIX, arr)
        np.testing.assert_array_equal(p.to_array(), arr)  # exact, no rounding
        assert Parameters(SIX, p.to_array()) == p
        assert Parameters(SIX, p.to_dict()) == p
        assert Parameters(SIX, p) == p  # a Parameters is a Mapping
        assert hash(Parameters(SIX, arr)) == hash(p)

    def test_mapping_in_any_order(self):
        rev = dict(reversed(list(CANONICAL_TRUTH.items())))
        assert Parameters(SIX, rev) == Parameters(SIX, CANONICAL_TRUTH)

    def test_replace(self):
        p = GeneralizedBoucWen().params(CANONICAL_TRUTH)
        q = p.replace(n=2.5, c=0.1)
        assert q["n"] == 2.5 and q["c"] == 0.1 and q["alpha"] == p["alpha"]
        assert p["n"] == 3.0  # the original is unchanged
        with pytest.raises(ValueError, match="parameter n must be > 0"):
            p.replace(n=0.0)
        with pytest.raises(ValueError, match="unknown parameter 'q'"):
            p.replace(q=1.0)

    def test_missing(self):
        d = dict(CANONICAL_TRUTH)
        del d["gamma"]
        with pytest.raises(ValueError, match="missing parameter 'gamma'"):
            Parameters(SIX, d)
        with pytest.raises(ValueError, match="missing parameter 'm'"):
            GeneralizedBoucWen().params(c=0.05)

    def test_unknown(self):
        with pytest.raises(ValueError, match="unknown parameter 'delta'"):
            Parameters(SIX, {**CANONICAL_TRUTH, "delta": 1.0})

    @pytest.mark.parametrize("name", SIX)
    @pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
    def test_non_finite(self, name, bad):
        with pytest.raises(ValueError, match=f"parameter {name} must be finite"):
            Parameters(SIX, {**CANONICAL_TRUTH, name: bad})

    @pytest.mark.parametrize("name", ["m", "n"])
    @pytest.mark.parametrize("bad", [0.0, -0.5])
    def test_exponents_positive(self, name, bad):
        with pytest.raises(ValueError, match=f"parameter {name} must be > 0, got {bad!r}"):
            Parameters(SIX, {**CANONICAL_TRUTH, name: bad})

    def test_other_signs_allowed(self):
        # the experimental sets have gamma < 0; c = 0 is the Bouc-Wen limit
        Parameters(SIX, TABLE6)
        Parameters(SIX, {**CANONICAL_TRUTH, "c": 0.0, "beta": -1.0})

    def test_wrong_array_shape(self):
        with pytest.raises(ValueError, match=r"parameter array must have shape \(6,\).*got shape \(5,\)"):
            Parameters(SIX, np.ones(5))
        with pytest.raises(ValueError, match=r"parameter array must have shape \(6,\).*got shape \(1, 6\)"):
            Parameters(SIX, np.ones((1, 6)))

    def test_wrong_types(self):
        with pytest.raises(TypeError, match="parameter c must be a real number"):
            Parameters(SIX, {**CANONICAL_TRUTH, "c": "0.05x"})
        with pytest.raises(TypeError, match="parameter c must be a real number"):
            Parameters(SIX, {**CANONICAL_TRUTH, "c": [0.05, 0.06]})
        with pytest.raises(TypeError, match="parameter values must be a mapping or a sequence of 6 numbers"):
            Parameters(SIX, ["a"] * 6)
        with pytest.raises(TypeError, match="either values or keyword arguments"):
            GeneralizedBoucWen().params(CANONICAL_TRUTH, c=0.1)

    def test_bouc_wen_has_no_damping_parameters(self, canonical):
        """BoucWen (Eq. 2) drops c and m: four names, and c or m is refused by name."""
        bw = BoucWen()
        assert bw.param_names == BW4
        assert set(bw.default_bounds) == set(BW4)
        with pytest.raises(ValueError, match="unknown parameter 'c'"):
            bw.params(CANONICAL_TRUTH)
        with pytest.raises(ValueError, match="unknown parameter 'c'"):
            bw.params(GeneralizedBoucWen().params(CANONICAL_TRUTH))
        sim = bw.simulate(BW_TRUTH, canonical)
        assert np.all(sim.z_md == 0.0)
        np.testing.assert_array_equal(sim.z, sim.z_bw)


# --------------------------------------------------------------------------
# Model specifications
# --------------------------------------------------------------------------
@pytest.mark.parametrize("cls, name, eq", [(BoucWen, "bw", "Eq. 2"), (CoupledBoucWen, "coupled", "Eq. 5"),
                                           (GeneralizedBoucWen, "present", "Eq. 6")])
def test_model_specification(cls, name, eq):
    model = cls()
    assert model.name == name
    assert eq in model.equations
    assert tuple(model.default_bounds) == model.param_names
    for lo, hi in model.default_bounds.values():
        assert lo < hi
    assert get_model(name) == model
    assert get_model(cls) == model
    assert get_model(model) is model
    assert MODELS[name] is cls
    # the canonical truth lies inside the default bounds
    for k in model.param_names:
        lo, hi = model.default_bounds[k]
        assert lo <= CANONICAL_TRUTH[k] <= hi


def test_default_model_is_the_present_one():
    assert get_model("present") == GeneralizedBoucWen()
    assert get_model(" Present ") == GeneralizedBoucWen()


def test_get_model_rejects():
    with pytest.raises(ValueError, match="unknown model 'wen'; expected one of"):
        get_model("wen")
    with pytest.raises(TypeError, match="model must be a HysteresisModel"):
        get_model(3)


def test_eq1_helpers_round_trip():
    rng = np.random.default_rng(0)
    x, z = rng.normal(size=50), rng.normal(size=50)
    f = restoring_force(x, z, k=154.1, k_n=20.0)
    np.testing.assert_allclose(f, 154.1 * x + 20.0 * z, rtol=1e-15)
    np.testing.assert_allclose(z_from_force(f, x, k=154.1, k_n=20.0), z, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="k_n must be non-zero"):
        z_from_force(f, x, k=1.0, k_n=0.0)
    with pytest.raises(ValueError, match="same shape"):
        restoring_force(x, z[:-1], 1.0, 1.0)
    with pytest.raises(ValueError, match="f and x must have the same shape"):
        z_from_force(f[:-1], x, 1.0, 1.0)
    with pytest.raises(ValueError, match="k must be finite"):
        restoring_force(x, z, math.nan, 1.0)


# --------------------------------------------------------------------------
# Bad input to simulate / simulate_batch
# --------------------------------------------------------------------------
class TestSimulateInput:
    def test_excitation_type(self):
        with pytest.raises(TypeError, match="excitation must be an Excitation"):
            GeneralizedBoucWen().simulate(CANONICAL_TRUTH, np.sin(np.linspace(0, 10, 100)))
        with pytest.raises(TypeError, match="excitation must be an Excitation"):
            GeneralizedBoucWen().simulate_batch(np.ones((2, 6)), None)

    def test_z0(self, canonical):
        with pytest.raises(ValueError, match="z0 must be finite, got nan"):
            GeneralizedBoucWen().simulate(CANONICAL_TRUTH, canonical, z0=math.nan)
        with pytest.raises(ValueError, match="z0 must be finite, got inf"):
            GeneralizedBoucWen().simulate_batch(np.ones((2, 6)), canonical, z0=math.inf)
        with pytest.raises(TypeError, match="z0 must be a real number"):
            GeneralizedBoucWen().simulate(CANONICAL_TRUTH, canonical, z0=[0.1, 0.2])

    def test_substeps(self, canonical):
        with pytest.raises(ValueError, match="substeps must be >= 1, got 0"):
            GeneralizedBoucWen().simulate(CANONICAL_TRUTH, canonical, substeps=0)
        with pytest.raises(TypeError, match="substeps must be an integer, got 1.5"):
            GeneralizedBoucWen().simulate_batch(np.ones((2, 6)), canonical, substeps=1.5)

    @pytest.mark.parametrize("shape", [(6,), (3, 5), (2, 6, 1), (3, 4)])
    def test_thetas_shape(self, canonical, shape):
        with pytest.raises(ValueError, match=r"thetas must have shape \(P, 6\) with columns \(c, m, alpha"):
            GeneralizedBoucWen().simulate_batch(np.ones(shape), canonical)

    @pytest.mark.parametrize("model", [GeneralizedBoucWen(), BoucWen()], ids=["present", "bw"])
    def test_thetas_with_no_rows_give_an_empty_batch(self, canonical, model):
        z = model.simulate_batch(np.empty((0, model.n_params)), canonical)
        assert z.shape == (0, canonical.n_samples) and z.dtype == float
        with pytest.raises(ValueError, match="substeps must be >= 1, got 0"):
            model.simulate_batch(np.empty((0, model.n_params)), canonical, substeps=0)

    def test_thetas_shape_bw(self, canonical):
        with pytest.raises(ValueError, match=r"thetas must have shape \(P, 4\).*got shape \(2, 6\)"):
            BoucWen().simulate_batch(np.ones((2, 6)), canonical)

    def test_thetas_type(self, canonical):
        with pytest.raises(TypeError, match=r"thetas must be a numeric array of shape \(P, 6\)"):
            GeneralizedBoucWen().simulate_batch([["a"] * 6], canonical)

    def test_params_validated_in_simulate(self, canonical):
        with pytest.raises(ValueError, match="parameter m must be > 0"):
            GeneralizedBoucWen().simulate({**CANONICAL_TRUTH, "m": -1.0}, canonical)
        with pytest.raises(ValueError, match="missing parameter 'c'"):
            CoupledBoucWen().simulate(BW_TRUTH, canonical)


def test_simulate_accepts_parameters_or_mapping(canonical):
    model = GeneralizedBoucWen()
    a = model.simulate(CANONICAL_TRUTH, canonical).z
    b = model.simulate(model.params(CANONICAL_TRUTH), canonical).z
    c = model.simulate(CoupledBoucWen().params(CANONICAL_TRUTH), canonical).z  # same names
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


# --------------------------------------------------------------------------
# Properties of the simulator
# --------------------------------------------------------------------------
@pytest.mark.parametrize("model, params", [(GeneralizedBoucWen(), CANONICAL_TRUTH), (GeneralizedBoucWen(), TABLE6),
                                           (BoucWen(), BW_TRUTH)], ids=["present", "present_t6", "bw"])
@pytest.mark.parametrize("exc", [harmonic(1.0, 2.7), swept_sine(1.0, 10.0, 4.0)], ids=["harmonic", "sweep"])
@pytest.mark.parametrize("lam", [0.25, 2.0, 3.7])
def test_bouc_wen_part_is_rate_independent(model, params, exc, lam):
    """z_BW(t) of x(t) equals z_BW(lam t) of x(lam t), and z_MD scales as lam^m.

    The phase advance per sample is unchanged by time scaling, so the default
    grid has the same substeps and every Runge--Kutta increment ``h * rate`` is
    the same number: equality holds to rounding (1e-12), not just to the
    integration error. Catches a Bouc--Wen increment that is not homogeneous of
    degree one in the velocity (a missing |xdot| or xdot factor, a term using h
    without the velocity, a damping term leaking into the z_BW state of Eq. 6)
    and a damping term with the wrong exponent.
    """
    fast = exc.time_scaled(lam)
    assert fast.integration_grid().substeps == exc.integration_grid().substeps
    a = model.simulate(params, exc)
    b = model.simulate(params, fast)
    np.testing.assert_allclose(b.t, a.t / lam, rtol=1e-15)
    np.testing.assert_allclose(b.z_bw, a.z_bw, rtol=0, atol=1e-12)
    m = params.get("m", 1.0)
    np.testing.assert_allclose(b.z_md, lam**m * a.z_md, rtol=1e-12, atol=1e-14)
    if model.name == "present":  # the total force is rate dependent
        assert np.max(np.abs(b.z - a.z)) > 1e-3


def test_coupled_state_is_rate_dependent():
    """In Eq. 5 the Bouc--Wen terms see the damping force, so even the state w
    changes with the rate: a coupled kernel that dropped the damping from the
    Bouc--Wen terms would pass the rate-independence test above and fail here."""
    exc = harmonic(1.0, 2.7)
    a = CoupledBoucWen().simulate(CANONICAL_TRUTH, exc)
    b = CoupledBoucWen().simulate(CANONICAL_TRUTH, exc.time_scaled(2.0))
    assert np.max(np.abs(b.z_bw - a.z_bw)) > 1e-2


N1_CASES = [
    # alpha, beta, gamma, z0
    (1.0, 0.8, 0.2, 0.0),
    (1.0, 0.8, 0.2, 0.3),  # below z_u
    (2.0, 0.5, 0.7, 3.0),  # above z_u = 1.667: decays towards it
    (0.5, 0.1, -0.05, 0.2),  # gamma < 0
]


@pytest.mark.parametrize("alpha, beta, gamma, z0", N1_CASES)
@pytest.mark.parametrize("model", [BoucWen(), GeneralizedBoucWen()], ids=["bw", "present"])
def test_n1_closed_form_on_loading(model, alpha, beta, gamma, z0):
    """n = 1, xdot > 0, z >= 0: z = z_u + (z0 - z_u) exp(-(beta + gamma)(x - x0)), z_u = alpha/(beta+gamma).

    Input: a quarter period of 2 sin(2 pi t) (monotone). The closed form is
    exact, so the error is the integration error alone: <= 1e-6 at the default
    grid and falling by > 12 when substeps double (fourth order, measured
    ~16). Catches sign errors in the beta or gamma terms, beta - gamma for
    beta + gamma, a wrong power of |z|, and an ignored z0. For the present
    model only z_BW follows the closed form (the damping is outside it).
    """
    exc = harmonic(2.0, 1.0, fs=200.0, cycles=0.25)
    assert np.all(exc.xdot > 0) and exc.integration_grid().n_reversals == 0
    params = dict(alpha=alpha, beta=beta, gamma=gamma, n=1.0)
    if model.name == "present":
        params.update(c=0.1, m=0.5)
    zu = alpha / (beta + gamma)
    exact = zu + (z0 - zu) * np.exp(-(beta + gamma) * (exc.x - exc.x[0]))
    errs = [np.max(np.abs(model.simulate(params, exc, z0=z0, substeps=s).z_bw - exact)) for s in (1, 2)]
    assert np.max(np.abs(model.simulate(params, exc, z0=z0).z_bw - exact)) <= 1e-6
    assert errs[0] / errs[1] > 12, errs
    assert np.ptp(exact) > 0.3  # the test is not vacuous


@pytest.mark.parametrize("alpha, beta, gamma", [(1.0, 0.8, 0.2), (0.5, 0.6, -0.2)])
def test_n1_closed_form_on_unloading(alpha, beta, gamma):
    """n = 1, xdot < 0, z > 0: dz/dx = alpha - (gamma - beta) z, so
    z = z_u' + (z0 - z_u') exp(-(gamma - beta)(x - x0)) with z_u' = alpha / (gamma - beta).

    Together with the loading branch this pins the |xdot| in the beta term: a
    kernel with beta xdot instead of beta |xdot| passes loading and fails here.
    """
    exc = harmonic(1.0, 1.0, fs=200.0, cycles=0.25, phase=math.pi / 2)  # x = cos(2 pi t), decreasing
    assert np.all(exc.xdot[1:] < 0)
    z0 = 2.0
    zu = alpha / (gamma - beta)
    exact = zu + (z0 - zu) * np.exp(-(gamma - beta) * (exc.x - exc.x[0]))
    assert exact.min() > 0  # z stays positive: the branch formula holds throughout
    sim = BoucWen().simulate(dict(alpha=alpha, beta=beta, gamma=gamma, n=1.0), exc, z0=z0)
    assert np.max(np.abs(sim.z - exact)) <= 1e-6


def _bound(alpha, beta, gamma, n, z0=0.0):
    return max(abs(z0), (alpha / (beta + gamma)) ** (1.0 / n))


BOUND_SETS = [
    # alpha, beta, gamma, n
    (1.0, 0.8, 0.2, 3.0),  # the canonical truth
    (1.0, 0.5, 0.5, 1.0),
    (2.0, 1.0, -0.5, 2.0),
    (0.5, 3.0, 0.1, 0.7),  # n < 1
    (1.0, 0.1, 0.1, 8.0),
    (0.8300, 0.1265, -0.0352, 5.1540),  # Table 5, 3 Hz
    (0.9614, 1.1226, -0.6724, 2.8639),  # Table 6
]


@pytest.mark.parametrize("alpha, beta, gamma, n", BOUND_SETS)
@pytest.mark.parametrize("z0_factor", [0.0, -0.5, 1.3])
def test_bound_of_z_bw(alpha, beta, gamma, n, z0_factor):
    """|z_BW| <= max(|z0|, (alpha/(beta+gamma))^(1/n)) for alpha > 0, beta + gamma > 0, beta >= gamma.

    The input (amplitude 5, 4 cycles) drives z_BW into saturation, so the
    bound is also *reached*: max |z_BW| >= 0.99 of it. Both sides matter: an
    overshoot catches a wrong sign or power in the dissipative terms, and the
    lower check catches a kernel that damps too much (e.g. a doubled beta),
    which would satisfy the bound trivially. Tolerance 1e-9 relative: RK4's
    stability function is positive on the negative real axis, so the
    discrete solution approaches the fixed point monotonically, without
    overshoot, and only rounding remains.
    """
    exc = harmonic(5.0, 2.0, cycles=4)
    zu_n = (alpha / (beta + gamma)) ** (1.0 / n)
    z0 = z0_factor * zu_n
    bound = _bound(alpha, beta, gamma, n, z0)
    sim = BoucWen().simulate(dict(alpha=alpha, beta=beta, gamma=gamma, n=n), exc, z0=z0)
    assert sim.finite
    peak = np.max(np.abs(sim.z_bw))
    assert peak <= bound * (1 + 1e-9)
    assert np.max(np.abs(sim.z_bw[exc.t > 0.25])) >= 0.99 * zu_n  # after the first half cycle


#: Real-axis stability limit of classical RK4: |R(h lambda)| <= 1 for -2.785 <= h lambda <= 0.
RK4_STABILITY = 2.785


def _stiffness(th4, exc):
    """Worst-case h |d zdot / dz| of Eq. 2 on the default grid: n |z|^(n-1) (|beta| + |gamma|) |xdot| h
    with |z| at its bound (columns alpha, beta, gamma, n)."""
    a, b, g, n = th4.T
    bound = (a / (b + g)) ** (1.0 / n)
    return exc.integration_grid().h.max() * n * bound ** (n - 1) * (np.abs(b) + np.abs(g)) * np.abs(exc.xdot).max()


def test_bound_random_sets():
    """The bound for 64 random sets drawn from the default bounds under the theorem's
    conditions, through simulate_batch of two models (present: z - z_MD), on a harmonic
    and a random input; seed 0.

    Every finite row obeys the bound, and every row that is not stiff for the explicit
    scheme (worst-case h lambda below RK4's stability limit; about 2/3 of the rows)
    is finite. Stiffer rows usually survive too, but need not: see the strict xfail below.
    """
    rng = np.random.default_rng(0)
    lo = np.array([GeneralizedBoucWen.default_bounds[k][0] for k in SIX])
    hi = np.array([GeneralizedBoucWen.default_bounds[k][1] for k in SIX])
    rows = []
    while len(rows) < 64:
        th = rng.uniform(lo, hi)
        if th[3] + th[4] > 0 and th[3] >= th[4]:
            rows.append(th)
    th = np.array(rows)
    bound = (th[:, 2] / (th[:, 3] + th[:, 4])) ** (1.0 / th[:, 5])
    for exc in (harmonic(1.0, 3.0), rail_unevenness(10.0, band=(0.5, 10.0), rms=1.0, seed=1)):
        calm = _stiffness(th[:, 2:], exc) < RK4_STABILITY
        assert calm.sum() >= 32
        z_bw = BoucWen().simulate_batch(th[:, 2:], exc)
        finite = np.all(np.isfinite(z_bw), axis=1)
        assert np.all(finite[calm])
        assert np.all(np.max(np.abs(z_bw[finite]), axis=1) <= bound[finite] * (1 + 1e-9))
        z = GeneralizedBoucWen().simulate_batch(th, exc)
        zmd = th[:, :1] * np.abs(exc.xdot) ** th[:, 1:2] * np.sign(exc.xdot)
        np.testing.assert_array_equal(np.all(np.isfinite(z), axis=1), finite)
        assert np.all(np.max(np.abs(z - zmd)[finite], axis=1) <= bound[finite] * (1 + 1e-9) + 1e-12)


def test_stiff_set_inside_the_default_bounds_stays_finite():
    """Found by test_bound_random_sets (seed 0): bounded by 2.1, NaN on the default grid
    (worst-case h lambda ~ 1500, far past RK4's stability limit), finite and bounded from
    4 substeps on. The default path retries blown-up rows with RETRY_FACTOR x the substeps,
    so it must come out finite, within the bound, and equal to the explicit 4-substep run;
    a truly unbounded set (beta + gamma < 0 and beta < gamma: z grows without limit on
    loading) must still be NaN."""
    th = np.array([[7.90367701, 9.30261577, -9.28438881, 8.22171075]])
    exc = harmonic(1.0, 3.0)
    s = exc.integration_grid().substeps
    assert not np.all(np.isfinite(BoucWen().simulate_batch(th, exc, substeps=s)))  # the bare grid fails
    z = BoucWen().simulate_batch(th, exc)
    assert np.all(np.isfinite(z))
    bound = (th[0, 0] / (th[0, 1] + th[0, 2])) ** (1 / th[0, 3])
    assert np.max(np.abs(z)) <= bound * (1 + 1e-9)
    np.testing.assert_array_equal(z, BoucWen().simulate_batch(th, exc, substeps=RETRY_FACTOR * s))
    assert BoucWen().simulate(dict(zip(BoucWen.param_names, th[0])), exc).finite
    unbounded = np.array([[1.0, -2.0, -1.0, 3.0]])
    assert not np.any(np.isfinite(BoucWen().simulate_batch(unbounded, exc)[0, -1:]))


@pytest.mark.parametrize("params", [CANONICAL_TRUTH, TABLE5_3HZ, TABLE6])
def test_damping_term_is_exact(canonical, params):
    """Present model: z_MD = c |xdot|^m sgn(xdot) at the samples, to rounding,
    and z = z_BW + z_MD (Eq. 6a, 6c). Catches a damping term evaluated at the
    wrong time, with |xdot| and sgn mixed up, or integrated instead of closed form."""
    sim = GeneralizedBoucWen().simulate(params, canonical)
    v = canonical.xdot
    expected = params["c"] * np.abs(v) ** params["m"] * np.sign(v)
    np.testing.assert_allclose(sim.z_md, expected, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(sim.z, sim.z_bw + sim.z_md, rtol=0, atol=1e-15)
    assert np.max(np.abs(sim.z_md)) > 0.02


def test_coupled_differs_from_present(canonical):
    """With c > 0 the coupled model (Eq. 5) and the present one (Eq. 6) differ by
    far more than the integration error (1e-6): catches a coupled kernel that
    forgets to feed the damping into the Bouc--Wen terms."""
    a = GeneralizedBoucWen().simulate(CANONICAL_TRUTH, canonical)
    b = CoupledBoucWen().simulate(CANONICAL_TRUTH, canonical)
    assert np.max(np.abs(a.z - b.z)) > 1e-2
    # same instantaneous damping term in both
    np.testing.assert_allclose(b.z - b.z_bw, a.z_md, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("exc", [harmonic(1.0, 3.0), swept_sine(1.0, 10.0, 5.0)], ids=["harmonic", "sweep"])
def test_c0_reduces_to_bouc_wen(exc):
    """c = 0: present and coupled models both give Eq. 2 (to rounding), whatever m.
    Catches a damping term that does not vanish with c (e.g. c + ... or |xdot|^m alone)."""
    bw = BoucWen().simulate(BW_TRUTH, exc).z
    for m in (0.3, 0.6, 1.7):
        p = {**BW_TRUTH, "c": 0.0, "m": m}
        for model in (GeneralizedBoucWen(), CoupledBoucWen()):
            sim = model.simulate(p, exc)
            np.testing.assert_allclose(sim.z, bw, rtol=0, atol=1e-14)
            assert np.all(sim.z_md == 0.0)


# --------------------------------------------------------------------------
# simulate_batch
# --------------------------------------------------------------------------
BLOWUP = dict(c=0.05, m=0.6, alpha=1.0, beta=-2.0, gamma=-2.0, n=3.0)  # dz/dx = 1 + 4|z|^3 on loading


def _mixed_rows(model, count, seed):
    """Known sets, one that blows up, and random rows from the default bounds."""
    names = model.param_names
    fixed = [CANONICAL_TRUTH, TABLE5_3HZ, TABLE6, BLOWUP]
    rows = [[p[k] for k in names] for p in fixed]
    rng = np.random.default_rng(seed)
    lo = np.array([model.default_bounds[k][0] for k in names])
    hi = np.array([model.default_bounds[k][1] for k in names])
    while len(rows) < count:
        th = rng.uniform(lo, hi)
        if model.name != "bw":
            th[0] *= 0.1  # keep Eq. 5 out of its stiff range (c |xdot|^m above the bound)
        rows.append(th)
    rng.shuffle(rows)
    return np.array(rows[:count])


@pytest.mark.parametrize("model", [GeneralizedBoucWen(), CoupledBoucWen(), BoucWen()], ids=lambda m: m.name)
@pytest.mark.parametrize("count", [1, 7, _kernels.LANES - 1, _kernels.LANES, _kernels.LANES + 1,
                                   2 * _kernels.LANES + 3])
def test_batch_rows_equal_simulate(model, count):
    """Each row of simulate_batch equals simulate of that row, for P = 1, below,
    at and above the kernel's block of LANES rows, with mixed (also
    blowing-up) rows. Catches lanes that share state, a wrong block offset
    or a tail block that is skipped, overruns or is padded wrongly."""
    exc = harmonic(1.0, 3.0, cycles=3)
    th = _mixed_rows(model, count, seed=count)
    z = model.simulate_batch(th, exc)
    assert z.shape == (count, exc.n_samples)
    for i in range(count):
        zi = model.simulate(dict(zip(model.param_names, th[i])), exc).z
        np.testing.assert_array_equal(np.isnan(z[i]), np.isnan(zi))
        ok = np.isfinite(zi)
        np.testing.assert_allclose(z[i][ok], zi[ok], rtol=1e-13, atol=1e-14)


def test_batch_on_rows_not_a_multiple_of_lanes_is_order_independent():
    """Permuting the rows permutes the output (no row depends on its neighbours)."""
    model = GeneralizedBoucWen()
    exc = harmonic(1.0, 3.0, cycles=3)
    th = _mixed_rows(model, 13, seed=5)
    perm = np.random.default_rng(1).permutation(13)
    a = model.simulate_batch(th, exc)
    b = model.simulate_batch(th[perm], exc)
    np.testing.assert_allclose(b, a[perm], rtol=1e-13, atol=1e-14, equal_nan=True)


@pytest.mark.parametrize("model", [GeneralizedBoucWen(), CoupledBoucWen(), BoucWen()], ids=lambda m: m.name)
def test_blowup_is_quiet_nan(model, canonical):
    """A state that blows up (beta + gamma < 0: dz/dx = alpha + 4 |z|^3) gives NaN from
    the first bad sample on, finite before, with no exception and no warning;
    the other rows of its block are untouched."""
    p = {k: BLOWUP[k] for k in model.param_names}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sim = model.simulate(p, canonical)
        rows = np.array([[p[k] for k in model.param_names]] * 3)
        rows[1] = [CANONICAL_TRUTH[k] for k in model.param_names]
        zb = model.simulate_batch(rows, canonical)
    assert not sim.finite
    bad = np.flatnonzero(~np.isfinite(sim.z))
    first = bad[0]
    assert 0 < first < canonical.n_samples // 2
    assert np.all(np.isnan(sim.z[first:]))  # NaN, not inf, and it stays NaN
    assert np.all(np.isfinite(sim.z[:first]))
    np.testing.assert_array_equal(np.isnan(zb[0]), np.isnan(sim.z))
    good = model.simulate({k: CANONICAL_TRUTH[k] for k in model.param_names}, canonical).z
    np.testing.assert_allclose(zb[1], good, rtol=1e-13, atol=1e-14)


# --------------------------------------------------------------------------
# Pure-Python path of the kernels
# --------------------------------------------------------------------------
@pytest.mark.parametrize("code", [_kernels.PRESENT, _kernels.COUPLED, _kernels.BOUC_WEN])
def test_pure_python_kernel_agrees(code):
    """_simulate_block.py_func (and simulate_batch.py_func) give the compiled
    kernel's z: the compiled code is the readable loop, and no numba-only
    behaviour is relied on. Short input (1.5 cycles) to keep the Python loop fast."""
    exc = harmonic(1.0, 3.0, cycles=1.5)
    g = exc.integration_grid()
    th = np.array([[0.05, 0.6, 1.0, 0.8, 0.2, 3.0], [0.024, 0.7973, 0.83, 0.1265, -0.0352, 5.154],
                   [0.0055, 0.77, 0.9614, 1.1226, -0.6724, 2.8639]])
    if code == _kernels.BOUC_WEN:
        th[:, 0], th[:, 1] = 0.0, 1.0
    args = (code, th, 0.1, g.h, g.v_node, g.v_mid, g.sample_node, g.v_sample)
    z_c, zbw_c = np.empty((3, exc.n_samples)), np.empty((3, exc.n_samples))
    _kernels._simulate_block(*args, z_c, zbw_c)
    py_block = _kernels._simulate_block.py_func
    py_batch = _kernels.simulate_batch.py_func
    mp = pytest.MonkeyPatch()
    try:
        for name in ("_sign", "_bw_rate", "_damping", "_simulate_block"):
            mp.setattr(_kernels, name, getattr(_kernels, name).py_func)
        z_p, zbw_p = np.empty_like(z_c), np.empty_like(z_c)
        py_block(*args, z_p, zbw_p)
        z_pb = py_batch(*args)
    finally:
        mp.undo()
    np.testing.assert_allclose(z_p, z_c, rtol=0, atol=1e-13)
    np.testing.assert_allclose(zbw_p, zbw_c, rtol=0, atol=1e-13)
    np.testing.assert_allclose(z_pb, z_c, rtol=0, atol=1e-13)
    assert np.all(np.isfinite(z_c)) and np.max(np.abs(z_c)) > 0.5
