"""The bundled datasets: names, lengths, truth, noise, reproducibility, loader and CLI.

The expected truth, lengths and excitations below are written from the paper
(Section 3.4, Tables 5 and 6) and the documented designs, not read from the
files under test.
"""

import importlib.util
import json
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bayes_bw import list_datasets, load_dataset, rail_unevenness
from bayes_bw.cli import main
from bayes_bw.datasets import DEFAULT_DATASET, dataset_info, dataset_path

REPO = Path(__file__).resolve().parents[1]
GENERATOR = REPO / "data" / "make_datasets.py"

CANON = dict(c=0.05, m=0.6, alpha=1.0, beta=0.8, gamma=0.2, n=3.0)  # Section 3.4
TABLE5 = {
    3: dict(c=0.0240, m=0.7973, alpha=0.8300, beta=0.1265, gamma=-0.0352, n=5.1540),
    5: dict(c=0.0117, m=0.8973, alpha=0.7994, beta=0.0992, gamma=-0.0201, n=4.8739),
    7: dict(c=0.0083, m=0.9165, alpha=0.7907, beta=0.1166, gamma=-0.0265, n=4.5509),
}
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)


def _harmonic(truth, eps, amplitude, f):
    # 10 cycles at 200 Hz from t = 0: round(10 * 200 / f) samples
    return dict(truth=truth, eps=eps, kind="harmonic", amplitude=amplitude, frequency=f, n=round(10 * 200 / f))


EXPECTED = {
    "harmonic_3hz_1pct": _harmonic(CANON, 0.01, 1.0, 3.0),
    "harmonic_3hz_2pct": _harmonic(CANON, 0.02, 1.0, 3.0),
    "harmonic_3hz_5pct": _harmonic(CANON, 0.05, 1.0, 3.0),
    "harmonic_3hz_10pct": _harmonic(CANON, 0.10, 1.0, 3.0),
    "harmonic_1hz_5pct": _harmonic(CANON, 0.05, 1.0, 1.0),
    "harmonic_5hz_5pct": _harmonic(CANON, 0.05, 1.0, 5.0),
    "harmonic_7hz_5pct": _harmonic(CANON, 0.05, 1.0, 7.0),
    "table5_3hz": _harmonic(TABLE5[3], 0.02, 2.0, 3.0),
    "table5_5hz": _harmonic(TABLE5[5], 0.02, 2.0, 5.0),
    "table5_7hz": _harmonic(TABLE5[7], 0.02, 2.0, 7.0),
    "swept_sine_table6": dict(truth=TABLE6, eps=0.02, kind="swept_sine", amplitude=3.0, f_start=1.0, f_stop=10.0,
                              duration=20.0, n=4000),
    "rail_unevenness": dict(truth=CANON, eps=0.02, kind="rail_unevenness", rms=0.5, band=(0.5, 10.0), duration=20.0,
                            n=4000),
}


@pytest.fixture(scope="module")
def datasets():
    return {name: load_dataset(name) for name in EXPECTED}


def _load_generator():
    if not GENERATOR.is_file():
        pytest.skip("data/make_datasets.py is only in the source tree")
    if "make_datasets" in sys.modules:
        return sys.modules["make_datasets"]
    spec = importlib.util.spec_from_file_location("make_datasets", GENERATOR)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_datasets"] = mod  # dataclasses look their module up while the file executes
    spec.loader.exec_module(mod)
    return mod


def _true_velocity(exp, info):
    """Analytic velocity of the documented excitation (for the independent reference)."""
    if exp["kind"] == "harmonic":
        a, w = exp["amplitude"], 2 * np.pi * exp["frequency"]
        return lambda t: a * w * np.cos(w * t)
    if exp["kind"] == "swept_sine":
        a0, f0, f1, T = exp["amplitude"], exp["f_start"], exp["f_stop"], exp["duration"]
        r = (f1 - f0) / T

        def v(t):  # x = a0 (f/f0)^-1.5 sin(phi), f = f0 + r t, phi = 2 pi (f0 t + r t^2 / 2)
            f = f0 + r * t
            amp = a0 * (f / f0) ** -1.5
            phi = 2 * np.pi * (f0 * t + 0.5 * r * t * t)
            return -1.5 * amp * (r / f) * np.sin(phi) + amp * 2 * np.pi * f * np.cos(phi)

        return v
    # the profile's random coefficients come from its seed: x = sum a_j cos(w_j t) + b_j sin(w_j t)
    series = rail_unevenness(**{k: v for k, v in info.items() if k != "kind"}).velocity
    w, da, db = series.omega, -series.omega * series.a, series.omega * series.b
    return lambda t: np.sin(np.multiply.outer(t, w)) @ da + np.cos(np.multiply.outer(t, w)) @ db


def _true_displacement(exp, t):
    if exp["kind"] == "harmonic":
        return exp["amplitude"] * np.sin(2 * np.pi * exp["frequency"] * t)
    a0, f0, f1, T = exp["amplitude"], exp["f_start"], exp["f_stop"], exp["duration"]
    r = (f1 - f0) / T
    f = f0 + r * t
    return a0 * (f / f0) ** -1.5 * np.sin(2 * np.pi * (f0 * t + 0.5 * r * t * t))


# --------------------------------------------------------------------------
# names, lengths, truth, sidecar
# --------------------------------------------------------------------------
def test_the_bundled_names_are_the_documented_ones():
    assert set(list_datasets()) == set(EXPECTED)
    assert DEFAULT_DATASET == "harmonic_3hz_5pct"
    assert load_dataset().name == DEFAULT_DATASET
    gen = _load_generator()
    assert {s.name for s in gen.SPECS} == set(EXPECTED)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_dataset_has_documented_length_truth_and_sidecar(datasets, name):
    exp, data = EXPECTED[name], datasets[name]
    assert data.name == name
    assert data.n_samples == exp["n"]
    np.testing.assert_allclose(data.t, np.arange(exp["n"]) / 200.0, rtol=0, atol=1e-12)
    assert data.truth["model"] == "present"
    assert data.truth["params"] == exp["truth"]
    assert data.truth["eps"] == exp["eps"]
    assert data.true_params().to_dict() == exp["truth"]
    assert data.x_true is not None and data.z_true is not None
    prov = data.provenance
    assert prov["excitation"]["kind"] == exp["kind"]
    assert isinstance(prov["seed"], int)
    assert prov["noise_on"] == "both"
    assert prov["description"] == list_datasets()[name]
    if exp["kind"] == "harmonic":
        assert prov["excitation"]["amplitude"] == exp["amplitude"]
        assert data.fundamental == exp["frequency"] == prov["fundamental"]
    else:
        assert data.fundamental is None
    if exp["kind"] == "swept_sine":
        assert prov["excitation"]["slope_db_per_decade"] == -30.0
    assert dataset_info(name)["n_samples"] == exp["n"]


def test_noise_seeds_are_distinct(datasets):
    seeds = [d.provenance["seed"] for d in datasets.values()]
    assert len(set(seeds)) == len(seeds)


# --------------------------------------------------------------------------
# the noise-free signals against independent truth
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", [n for n in EXPECTED if EXPECTED[n]["kind"] != "rail_unevenness"])
def test_x_true_is_the_documented_excitation(datasets, name):
    data = datasets[name]
    np.testing.assert_allclose(data.x_true, _true_displacement(EXPECTED[name], data.t), rtol=0, atol=1e-12)


def test_rail_profile_is_band_limited_with_a_minus_30_db_per_decade_spectrum(datasets):
    data = datasets["rail_unevenness"]
    x = data.x_true
    T = data.n_samples / 200.0  # the profile is periodic over the 20 s record: FFT bins j / T are exact
    power = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(x.size, 1 / 200.0)
    inband = (f >= 0.5 - 1e-9) & (f <= 10.0 + 1e-9)
    assert power[~inband].sum() < 1e-20 * power.sum()
    # log power = log S(f) + log E with E ~ Exp(1) per bin (a, b iid normal): slope of log10 P on
    # log10 f is -3 (-30 dB/decade) with standard error sd(log10 E) / (sqrt(K) sd(log10 f)),
    # sd(ln E) = pi / sqrt(6). Allow 5 standard errors.
    lf, lp = np.log10(f[inband]), np.log10(power[inband])
    slope = np.polyfit(lf, lp, 1)[0]
    se = (np.pi / np.sqrt(6) / np.log(10)) / (np.sqrt(lf.size) * lf.std())
    assert abs(slope - (-3.0)) < 5 * se
    assert f[inband].size == round((10.0 - 0.5) * T) + 1


REFERENCE_CASES = ["harmonic_1hz_5pct", "harmonic_3hz_5pct", "harmonic_5hz_5pct", "harmonic_7hz_5pct",
                   "table5_3hz", "table5_5hz", "table5_7hz", "swept_sine_table6", "rail_unevenness"]


@pytest.mark.parametrize("name", REFERENCE_CASES)
def test_z_true_matches_a_tight_scipy_integration(datasets, name):
    """z_true is the present model (Eq. 6a-c) of the documented truth and input.

    Reference: z_BW of Eq. 6b by DOP853 (rtol 1e-11) plus the closed-form
    z_MD = c |xdot|^m sgn(xdot). The tolerance 1e-6 is the accuracy the
    simulator documents for its default step (excitation.MAX_PHASE_STEP).
    """
    data = datasets[name]
    p = data.truth["params"]
    c, m, a, b, g, n = (p[k] for k in ("c", "m", "alpha", "beta", "gamma", "n"))
    v = _true_velocity(EXPECTED[name], data.provenance["excitation"])

    def rhs(t, y):
        vt, z = v(t), y[0]
        return [a * vt - b * abs(vt) * abs(z) ** (n - 1) * z - g * vt * abs(z) ** n]

    t = data.t
    sol = solve_ivp(rhs, (t[0], t[-1]), [0.0], method="DOP853", rtol=1e-11, atol=1e-13, t_eval=t,
                    max_step=0.5 * (t[1] - t[0]))
    assert sol.success
    vt = v(t)
    z_ref = sol.y[0] + c * np.abs(vt) ** m * np.sign(vt)
    assert np.max(np.abs(data.z_true - z_ref)) < 1e-6


def test_same_truth_and_input_give_identical_noise_free_force(datasets):
    ref = datasets["harmonic_3hz_5pct"]
    for name in ("harmonic_3hz_1pct", "harmonic_3hz_2pct", "harmonic_3hz_10pct"):
        np.testing.assert_array_equal(datasets[name].x_true, ref.x_true)
        np.testing.assert_array_equal(datasets[name].z_true, ref.z_true)


# --------------------------------------------------------------------------
# Eq. 15 noise
# --------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(EXPECTED))
def test_noise_is_eq15_at_the_recorded_eps_on_x_and_z(datasets, name):
    """Standardised residuals r = (y~ - y) / (eps |y|) are iid N(0, 1) for y = x and z.

    For N iid standard normals the sample mean has sd 1/sqrt(N) and the
    sample variance sd sqrt(2/(N-1)); the correlation of two independent
    series has sd ~ 1/sqrt(N). Each check allows 5 sd (two-sided tail
    5.7e-7 per check). With N = 286 (the shortest record) a variance off by
    more than 0.42, i.e. eps off by a factor 1.19, fails.
    """
    data = datasets[name]
    eps = data.truth["eps"]
    res = {}
    for col in ("x", "z"):
        y, y_true = getattr(data, col), getattr(data, col + "_true")
        zero = y_true == 0
        assert np.all(y[zero] == 0)  # multiplicative noise vanishes with the signal
        r = (y[~zero] - y_true[~zero]) / (eps * np.abs(y_true[~zero]))
        N = r.size
        assert N >= data.n_samples - 25
        assert abs(r.mean()) < 5 / np.sqrt(N), col
        assert abs(r.var(ddof=1) - 1.0) < 5 * np.sqrt(2 / (N - 1)), col
        res[col] = (r, ~zero)
    both = res["x"][1] & res["z"][1]
    rx = (data.x[both] - data.x_true[both]) / (eps * np.abs(data.x_true[both]))
    rz = (data.z[both] - data.z_true[both]) / (eps * np.abs(data.z_true[both]))
    assert abs(np.corrcoef(rx, rz)[0, 1]) < 5 / np.sqrt(both.sum())


# --------------------------------------------------------------------------
# reproducibility
# --------------------------------------------------------------------------
def test_generator_check_reproduces_every_file_bit_for_bit():
    if not GENERATOR.is_file():
        pytest.skip("data/make_datasets.py is only in the source tree")
    proc = subprocess.run([sys.executable, str(GENERATOR), "--check"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{len(EXPECTED)} datasets reproduced bit for bit" in proc.stdout


def test_generator_check_reports_changed_missing_and_stray_files(tmp_path):
    gen = _load_generator()
    for p in Path(gen.PACKAGE_DIR).iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    csv = tmp_path / "table5_5hz.csv"
    lines = csv.read_text().splitlines()
    lines[10] = lines[10].replace("1", "2", 1)
    csv.write_text("\n".join(lines) + "\n")
    (tmp_path / "rail_unevenness.json").unlink()
    (tmp_path / "extra.csv").write_text("t,x,z\n")
    problems = gen.check(tmp_path)
    assert len(problems) == 3, problems
    assert any(p.startswith("table5_5hz.csv: differs (first difference at line 11") for p in problems)
    assert any(p.startswith("rail_unevenness.json: missing") for p in problems)
    assert any(p.startswith("extra.csv: in") for p in problems)
    assert gen.main(["--check", "--out", str(tmp_path)]) == 1


def test_files_are_small():
    sizes = {p.name: p.stat().st_size for p in dataset_path(DEFAULT_DATASET).parent.iterdir()
             if p.suffix in (".csv", ".json")}
    assert len(sizes) == 2 * len(EXPECTED)
    assert max(sizes.values()) < 400_000
    assert sum(sizes.values()) < 3_000_000


# --------------------------------------------------------------------------
# loader
# --------------------------------------------------------------------------
def test_loads_from_any_directory_via_the_package(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = dataset_path("table5_5hz")
    assert path.parent == Path(str(resources.files("bayes_bw").joinpath("datasets")))
    assert path.with_suffix(".json").is_file()
    assert load_dataset("table5_5hz").n_samples == 400


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ValueError, match=r"unknown dataset 'harmonic_3hz'; available datasets: .*harmonic_3hz_5pct"):
        load_dataset("harmonic_3hz")
    with pytest.raises(ValueError, match="unknown dataset 'table5_3hz.csv'"):
        dataset_path("table5_3hz.csv")
    with pytest.raises(TypeError, match="name must be a str"):
        load_dataset(3)


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
def test_cli_datasets_lists_every_dataset(capsys):
    assert main(["datasets"]) == 0
    out = capsys.readouterr().out
    for name in EXPECTED:
        assert name in out
    assert f"default for `bayes-bw fit`: {DEFAULT_DATASET}" in out


def test_cli_datasets_json(capsys):
    assert main(["datasets", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(list_datasets())
    by_name = {r["name"]: r for r in rows}
    assert by_name[DEFAULT_DATASET]["default"] is True
    assert sum(r["default"] for r in rows) == 1
    for name, exp in EXPECTED.items():
        assert by_name[name]["n_samples"] == exp["n"]
        assert by_name[name]["truth"]["eps"] == exp["eps"]
        assert Path(by_name[name]["path"]).is_file()


def test_cli_datasets_bad_option_is_one_line_exit_2(capsys):
    assert main(["datasets", "--frobnicate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unrecognized arguments: --frobnicate" in err
