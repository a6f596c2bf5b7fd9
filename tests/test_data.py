"""Datasets: Eq. 15 synthetic data, CSV + JSON sidecar files, Eq. 1 and Eq. 16."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from bayes_bw import (
    CANONICAL_TRUTH,
    BoucWen,
    Dataset,
    GeneralizedBoucWen,
    harmonic,
    read_csv,
    relative_error_Ez,
    swept_sine,
    synthetic,
    write_csv,
)
from bayes_bw.data import DataFileError

EPS = 0.05


@pytest.fixture(scope="module")
def canonical():
    return harmonic(1.0, 3.0)


@pytest.fixture(scope="module")
def noisy(canonical):
    return synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, canonical, noise=EPS, seed=1, name="canonical_5pct")


# --------------------------------------------------------------------------
# synthetic (Eq. 15)
# --------------------------------------------------------------------------
def test_synthetic_keeps_the_truth(canonical, noisy):
    sim = GeneralizedBoucWen().simulate(CANONICAL_TRUTH, canonical)
    np.testing.assert_array_equal(noisy.t, canonical.t)
    np.testing.assert_array_equal(noisy.x_true, canonical.x)
    np.testing.assert_array_equal(noisy.z_true, sim.z)
    assert noisy.truth == {"model": "present", "params": CANONICAL_TRUTH, "eps": EPS}
    assert noisy.true_params() == GeneralizedBoucWen().params(CANONICAL_TRUTH)
    assert noisy.true_params(BoucWen()) is None  # the truth belongs to another model
    assert noisy.fundamental == 3.0
    assert noisy.provenance["seed"] == 1 and noisy.provenance["excitation"]["kind"] == "harmonic"
    assert noisy.n_samples == 667


def test_eq15_noise_statistics(canonical):
    """(z~ - z) / |z| and (x~ - x) / |x| are eps n with n iid standard normal, independent.

    Pooled over 10 seeds (M = 6670 values each; samples with x = 0 dropped for x,
    where Eq. 15 leaves x unchanged). For iid N(0, eps^2) values the sample mean
    is N(0, eps^2 / M) and, from (M - 1) s^2 / eps^2 ~ chi^2_(M-1), s / eps is
    approximately N(1, 1 / (2 (M - 1))): sd 0.0087. The correlation of the two
    is approximately N(0, 1 / M). Tolerances: 4 sd each. A noise scaled by
    eps (not eps |z|), or by eps^2, or the same n for x and z, fails.
    """
    model = GeneralizedBoucWen()
    rz, rx = [], []
    for seed in range(10):
        d = synthetic(model, CANONICAL_TRUTH, canonical, noise=EPS, seed=seed)
        rz.append((d.z - d.z_true) / np.abs(d.z_true))
        keep = d.x_true != 0
        np.testing.assert_array_equal(d.x[~keep], 0.0)
        r = np.full(d.n_samples, np.nan)
        r[keep] = (d.x[keep] - d.x_true[keep]) / np.abs(d.x_true[keep])
        rx.append(r)
    rz, rx = np.concatenate(rz), np.concatenate(rx)
    both = np.isfinite(rx)
    for r in (rz, rx[both]):
        M = r.size
        assert abs(r.mean()) < 4 * EPS / math.sqrt(M)
        assert abs(r.std(ddof=1) / EPS - 1) < 4 / math.sqrt(2 * (M - 1))
    assert abs(np.corrcoef(rz[both], rx[both])[0, 1]) < 4 / math.sqrt(both.sum())


@pytest.mark.parametrize("noise_on, x_noisy, z_noisy", [("both", True, True), ("x", True, False),
                                                        ("z", False, True), ("none", False, False)])
def test_noise_on(canonical, noise_on, x_noisy, z_noisy):
    d = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, canonical, noise=EPS, seed=0, noise_on=noise_on)
    assert (np.max(np.abs(d.x - d.x_true)) > 0) == x_noisy
    assert (np.max(np.abs(d.z - d.z_true)) > 0) == z_noisy


def test_zero_noise_is_the_simulation(canonical):
    d = synthetic(GeneralizedBoucWen(), CANONICAL_TRUTH, canonical, noise=0.0, seed=0)
    np.testing.assert_array_equal(d.x, canonical.x)
    np.testing.assert_array_equal(d.z, d.z_true)


def test_seed_reproducible(canonical):
    model = GeneralizedBoucWen()
    a = synthetic(model, CANONICAL_TRUTH, canonical, noise=EPS, seed=42)
    b = synthetic(model, CANONICAL_TRUTH, canonical, noise=EPS, seed=42)
    c = synthetic(model, CANONICAL_TRUTH, canonical, noise=EPS, seed=43)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.z, b.z)
    assert np.max(np.abs(a.z - c.z)) > 1e-3


@pytest.mark.parametrize(
    "kwargs, exc_type, match",
    [
        (dict(noise=-0.01), ValueError, "noise must be >= 0, got -0.01"),
        (dict(noise=math.nan), ValueError, "noise must be finite"),
        (dict(noise_on="y"), ValueError, "noise_on must be 'both', 'z', 'x' or 'none', got 'y'"),
        (dict(params={**CANONICAL_TRUTH, "n": 0.0}), ValueError, "parameter n must be > 0"),
        (dict(params={**CANONICAL_TRUTH, "beta": -2.0, "gamma": -2.0}), ValueError, "blows up"),
        (dict(excitation=np.zeros(10)), TypeError, "excitation must be an Excitation"),
        (dict(model="wen"), ValueError, "unknown model 'wen'"),
    ],
)
def test_synthetic_bad_input(canonical, kwargs, exc_type, match):
    args = dict(model="present", params=CANONICAL_TRUTH, excitation=canonical, noise=EPS, seed=0)
    args.update(kwargs)
    with pytest.raises(exc_type, match=match):
        synthetic(**args)


# --------------------------------------------------------------------------
# Dataset
# --------------------------------------------------------------------------
def test_dataset_validates():
    t = np.arange(20) / 200.0
    with pytest.raises(ValueError, match=r"z must have length 20 \(same as t\), got 19"):
        Dataset(t=t, x=np.sin(t), z=np.sin(t)[:-1])
    with pytest.raises(ValueError, match=r"z has 1 non-finite value\(s\) at index 3"):
        Dataset(t=t, x=np.sin(t), z=np.where(np.arange(20) == 3, np.inf, 0.0))
    with pytest.raises(ValueError, match="t must be evenly sampled"):
        Dataset(t=t**1.5, x=np.sin(t), z=np.sin(t))
    with pytest.raises(ValueError, match=r"f must have length 20"):
        Dataset(t=t, x=np.sin(t), z=np.sin(t), f=np.ones(3))
    with pytest.raises(ValueError, match="k must be finite"):
        Dataset(t=t, x=np.sin(t), z=np.sin(t), k=math.nan)


def test_dataset_excitation_uses_the_recorded_fundamental(noisy):
    exc = noisy.excitation()
    assert exc.info["method"] == "fourier" and exc.info["fundamental"] == 3.0
    assert noisy.excitation(method="savgol").info["method"] == "savgol"
    with pytest.raises(ValueError, match="method must be 'auto', 'fourier', 'savgol' or 'spline', got 'x'"):
        noisy.excitation(method="x")


# --------------------------------------------------------------------------
# CSV + sidecar
# --------------------------------------------------------------------------
def _assert_same(a: Dataset, b: Dataset, *, metadata=True):
    for col in ("t", "x", "z", "xdot", "xddot", "f", "x_true", "z_true"):
        va, vb = getattr(a, col), getattr(b, col)
        if va is None:
            assert vb is None, col
        else:
            np.testing.assert_array_equal(va, vb, err_msg=col)  # exact: 17 significant digits
    if metadata:
        assert (a.k, a.k_n, a.units, a.truth, a.provenance, a.name) == (b.k, b.k_n, b.units, b.truth,
                                                                         b.provenance, b.name)


def test_csv_round_trip_is_exact(tmp_path, noisy):
    path = noisy.to_csv(tmp_path / "run" / "canonical.csv")
    assert path.is_file() and path.with_suffix(".json").is_file()
    assert path.read_text().splitlines()[0] == "t,x,z,x_true,z_true"
    side = json.loads(path.with_suffix(".json").read_text())
    assert side["format"] == "bayes_bw dataset" and side["truth"]["eps"] == EPS
    back = read_csv(path)
    _assert_same(noisy, back)
    assert back.fundamental == 3.0
    assert back.true_params() == noisy.true_params()


def test_csv_round_trip_with_optional_columns(tmp_path):
    exc = swept_sine(1.0, 10.0, 2.0)
    rng = np.random.default_rng(0)
    z = rng.normal(size=exc.n_samples) / 3.0
    k, k_n = 154.1e3, 2.5e3
    d = Dataset(t=exc.t, x=exc.x, z=z, xdot=exc.xdot, xddot=exc.xddot, f=k * exc.x + k_n * z, k=k, k_n=k_n,
                units={"t": "s", "x": "mm", "z": "mm", "f": "N"}, provenance={"rig": "guide roller"}, name="sweep")
    path = write_csv(d, tmp_path / "sweep.csv")
    assert path.read_text().splitlines()[0] == "t,x,z,xdot,xddot,f"
    _assert_same(d, read_csv(path))


def test_csv_without_sidecar_still_loads(tmp_path, noisy):
    path = noisy.to_csv(tmp_path / "bare.csv")
    path.with_suffix(".json").unlink()
    back = read_csv(path)
    _assert_same(noisy, back, metadata=False)
    assert back.truth is None and back.k is None and back.units == {} and back.name == "bare"
    assert back.fundamental is None
    # the record is recognised as periodic from x alone
    exc = back.excitation()
    assert exc.info["method"] == "fourier"
    assert exc.info["fundamental"] == pytest.approx(3.0, abs=2e-3)


def _write(path, text):
    path.write_text(text)
    return path


def test_z_from_force_with_k_and_k_n(tmp_path):
    """Eq. 1: a CSV with t, x, f gives z = (f - k x) / k_n, with k, k_n as arguments
    or from the sidecar; arguments override the sidecar."""
    exc = harmonic(2.0, 3.0)
    z = 0.4 * np.sin(2 * np.pi * 3 * exc.t + 0.7)
    k, k_n = 68.6, 12.5
    f = k * exc.x + k_n * z
    rows = "\n".join(f"{a!r},{b!r},{c!r}" for a, b, c in zip(exc.t.tolist(), exc.x.tolist(), f.tolist()))
    path = _write(tmp_path / "force.csv", "t,x,f\n" + rows + "\n")
    d = read_csv(path, k=k, k_n=k_n)
    np.testing.assert_allclose(d.z, z, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(d.f, f)
    assert (d.k, d.k_n) == (k, k_n)
    with pytest.raises(ValueError, match="missing column 'z'; give z, or f together with k and k_n"):
        read_csv(path)
    path.with_suffix(".json").write_text(json.dumps({"k": k, "k_n": k_n}))
    np.testing.assert_allclose(read_csv(path).z, z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(read_csv(path, k_n=2 * k_n).z, z / 2, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="k_n must be non-zero"):
        read_csv(path, k_n=0.0)


GOOD = "t,x,z\n" + "".join(f"{i / 200!r},{math.sin(i / 10)!r},{math.cos(i / 10)!r}\n" for i in range(12))


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,z\n0,1\n", "missing column 'x'; expected columns t, x, z"),
        ("t,x,z,q\n" + "0,0,0,0\n" * 12, "unknown column 'q'; expected columns t, x, z and optionally xdot"),
        ("t,x,x\n0,0,0\n", "column 'x' appears twice"),
        ("t,x,z\n0,0,0\n0.005,a,0\n", r"line 3 has a non-numeric value: '0.005,a,0'"),
        ("t,x,z\n0,0,0\n0.005,1\n", "line 3 has 2 fields, header has 3"),
        ("", "file is empty"),
        ("t,x,z\n", "no data rows after the header"),
        ("t,x,z\n" + "".join(f"{i},0,0\n" for i in range(3)), "t must have at least 8 samples, got 3"),
        ("t,x,z\n" + "".join(f"{i * i},0,0\n" for i in range(12)), "t must be evenly sampled"),
    ],
    ids=["missing", "unknown", "duplicate", "non_numeric", "fields", "empty", "header_only",
         "too_few", "uneven"],
)
def test_read_csv_errors(tmp_path, text, match):
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(ValueError, match=match):
        read_csv(path)


def test_read_csv_reports_nan_rows_with_line_numbers(tmp_path):
    lines = GOOD.splitlines()
    lines[3] = lines[3].split(",")[0] + ",nan," + lines[3].split(",")[2]  # data row 3 = file line 4
    lines[6] = lines[6].split(",")[0] + "," + lines[6].split(",")[1] + ",inf"  # file line 7
    path = _write(tmp_path / "nan.csv", "# a comment line\n" + "\n".join(lines) + "\n")
    # the comment shifts every line by one
    with pytest.raises(ValueError, match=r"nan.csv: 2 row\(s\) with empty, NaN or inf values at line\(s\) 5, 8"):
        read_csv(path)


def test_read_csv_reports_empty_fields_like_nan(tmp_path):
    # pandas writes a missing value as an empty field
    lines = GOOD.splitlines()
    for i in (2, 5):
        t, x, z = lines[i].split(",")
        lines[i] = f"{t},,{z}"
    path = _write(tmp_path / "gaps.csv", "\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"gaps.csv: 2 row\(s\) with empty, NaN or inf values at line\(s\) 3, 6"):
        read_csv(path)


def test_read_csv_comments_and_blank_lines(tmp_path):
    path = _write(tmp_path / "c.csv", "# recorded on rig B\n\n" + GOOD.replace("\n", "\n\n", 2))
    d = read_csv(path)
    assert d.n_samples == 12


def test_read_csv_missing_file_and_bad_sidecar(tmp_path):
    with pytest.raises(FileNotFoundError, match="data file not found: .*nothere.csv"):
        read_csv(tmp_path / "nothere.csv")
    path = _write(tmp_path / "s.csv", GOOD)
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(ValueError, match="sidecar .*s.json.* is not valid JSON"):
        read_csv(path)


# -- hostile files: every one a one-line DataFileError naming the file and the line or key ---------------------
def test_read_csv_accepts_a_utf8_byte_order_mark(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())  # Excel's "CSV UTF-8"
    plain = read_csv(_write(tmp_path / "plain.csv", GOOD))
    np.testing.assert_array_equal(read_csv(path).x, plain.x)


@pytest.mark.parametrize("field", ["1_0", "\u0663", "\uff11.5", "0x10", "1e", "--1", "1.2.3"])
def test_read_csv_refuses_what_float_would_accept(tmp_path, field):
    # float() reads "1_0" as 10 and Arabic-Indic or full-width digits as numbers: refuse them
    text = GOOD.replace("\n0.005,", f"\n{field},", 1)
    match = rf"u.csv: line 3 has a non-numeric value: .*\(field {re.escape(repr(field))};"
    with pytest.raises(DataFileError, match=match):
        read_csv(_write(tmp_path / "u.csv", text))


def test_read_csv_reads_inf_and_nan_as_non_finite_rows(tmp_path):
    text = GOOD.replace("\n0.005,", "\n-Infinity,", 1).replace("\n0.01,", "\nNaN,", 1)
    with pytest.raises(DataFileError, match=r"2 row\(s\) with empty, NaN or inf values at line\(s\) 3, 4"):
        read_csv(_write(tmp_path / "n.csv", text))


def test_read_csv_binary_latin1_nul_and_huge_field(tmp_path):
    lat = tmp_path / "latin.csv"
    lat.write_bytes(GOOD.encode().replace(b"\n0.01,", b"\n0.01\xb0,", 1))  # Latin-1 degree sign on line 4
    with pytest.raises(DataFileError, match=r"latin.csv: line 4 is not UTF-8 text \(byte 0xb0\)"):
        read_csv(lat)
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"t,x,z\n0,0,0\n\x00\x01\x02")
    with pytest.raises(DataFileError, match=r"nul.csv: line 3 contains a NUL byte"):
        read_csv(nul)
    huge = _write(tmp_path / "huge.csv", "t,x,z\n0,0,0\n0,\"" + "1" * 140_000 + "\",0\n")
    with pytest.raises(DataFileError, match=r"huge.csv: line 3: field larger than field limit"):
        read_csv(huge)


def test_read_csv_of_a_directory_says_so(tmp_path):
    (tmp_path / "d.csv").mkdir()
    with pytest.raises(IsADirectoryError, match="data file .*d.csv' is a directory"):
        read_csv(tmp_path / "d.csv")


@pytest.mark.parametrize("sidecar, match", [
    ("[1, 2]", r"expected a JSON object at the top level, got list"),
    ("3", r"expected a JSON object at the top level, got int"),
    ('{"provenance": [1]}', r"key 'provenance' must be an object, got list"),
    ('{"provenance": {"excitation": "harmonic"}}', r"key 'provenance.excitation' must be an object, got str"),
    ('{"provenance": {"excitation": {"kind": "harmonic"}}}',
     r"key 'provenance.excitation' is harmonic but has no 'frequency' \(Hz\)"),
    ('{"provenance": {"excitation": {"kind": "harmonic", "frequency": "3"}}}',
     r"key 'provenance.excitation.frequency' must be a number > 0 \(Hz\), got '3'"),
    ('{"provenance": {"fundamental": -1}}', r"key 'provenance.fundamental' must be a number > 0"),
    ('{"units": "mm"}', r"key 'units' must be an object, got str"),
    ('{"units": {"x": 1}}', r"key 'units.x' must be a string"),
    ('{"k": "a"}', r"key 'k' must be a finite number or null"),
    ('{"truth": 1}', r"key 'truth' must be an object or null, got int"),
    ('{"truth": {"model": "wen", "params": {}}}',
     r"key 'truth.model' must name a model \(bw, coupled, present, oscillator-bw, "),
    ('{"truth": {"model": "present", "params": {"m": 0.6}}}', r"key 'truth.params' lacks 'c', 'alpha'"),
    ('{"truth": {"model": "bw", "params": {"alpha": 1, "beta": 1, "gamma": 0, "n": null}}}',
     r"key 'truth.params.n' must be a finite number, got None"),
    ('{"name": 5}', r"key 'name' must be a string"),
], ids=["list", "number", "provenance", "excitation", "no_frequency", "str_frequency", "fundamental", "units",
        "unit", "k", "truth", "model", "missing_param", "null_param", "name"])
def test_read_csv_checks_the_sidecar_keys(tmp_path, sidecar, match):
    path = _write(tmp_path / "s.csv", GOOD)
    path.with_suffix(".json").write_text(sidecar)
    with pytest.raises(DataFileError, match=r"sidecar '.*s.json': " + match):
        read_csv(path)


@pytest.mark.parametrize("factor", [1.01, 2.0, 0.99])
def test_read_csv_refuses_a_sidecar_fundamental_that_does_not_fit_x(tmp_path, noisy, factor):
    # the 3 Hz record with its sidecar frequency 1 % or 2x off: a Fourier input model at it drifts
    # |3 - 3 factor| x 3.33 s >= 0.1 periods, twice FUNDAMENTAL_DRIFT; the bundled records drift < 0.002
    path = noisy.to_csv(tmp_path / "f.csv")
    side = json.loads(path.with_suffix(".json").read_text())
    side["provenance"]["excitation"]["frequency"] = 3.0 * factor
    path.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(DataFileError, match=rf"key 'provenance.excitation.frequency' = {3 * factor:.6g} Hz "
                       r"disagrees with the fundamental detected in x, (3\.000|2\.999)\d* Hz"):
        read_csv(path)
    side["provenance"]["excitation"]["frequency"] = 1.5  # a subharmonic: its series holds x (harmonic 2)
    path.with_suffix(".json").write_text(json.dumps(side))
    assert read_csv(path).fundamental == 1.5


@pytest.mark.parametrize("scale, match", [
    (1e300, r"x reaches \|x\| = .*e\+300, above the largest usable magnitude \(1e\+150\)"),
    (1e-300, r"x is below the smallest usable magnitude \(largest \|x\| = .*e-300 < 1e-150\)"),
])
def test_dataset_refuses_unusable_magnitudes(noisy, scale, match):
    with pytest.raises(ValueError, match=match):
        Dataset(t=noisy.t, x=noisy.x * scale, z=noisy.z)
    with pytest.raises(ValueError, match=match.replace("x", "z")):
        Dataset(t=noisy.t, x=noisy.x, z=noisy.z * scale)


def test_synthetic_records_no_placeholder_units(noisy):
    assert noisy.units == {"t": "s"}


def test_write_csv_needs_csv_suffix(tmp_path, noisy):
    with pytest.raises(ValueError, match="path must end in .csv, got"):
        noisy.to_csv(tmp_path / "data.txt")


# --------------------------------------------------------------------------
# Eq. 16
# --------------------------------------------------------------------------
def test_relative_error_Ez():
    z = np.array([1.0, -2.0, 2.0])
    zh = np.array([1.0, -2.0, 1.0])
    assert relative_error_Ez(z, zh) == pytest.approx(1.0 / 3.0, rel=1e-15)
    assert relative_error_Ez(z, z) == 0.0
    with pytest.raises(ValueError, match="z_measured is all zero"):
        relative_error_Ez(np.zeros(3), z)
    with pytest.raises(ValueError, match=r"z_predicted must have length 3"):
        relative_error_Ez(z, z[:2])
    with pytest.raises(ValueError, match=r"z_predicted has 1 non-finite"):
        relative_error_Ez(z, np.array([1.0, np.nan, 1.0]))


def test_Ez_of_eq15_noise(canonical, noisy):
    """E_z between z~ and z is eps rms(|z| n) / rms(z) -> eps for Eq. 15 noise:
    sqrt(sum eps^2 z^2 n^2 / sum z^2) ~ eps (1 +- 4 sqrt(2 / N_eff) / 2)."""
    ez = relative_error_Ez(noisy.z, noisy.z_true)
    w = noisy.z_true**2 / np.sum(noisy.z_true**2)
    n_eff = 1.0 / np.sum(w**2)
    assert abs(ez / EPS - 1) < 2 * math.sqrt(2 / n_eff)


def test_as_int_maximum_bounds_seeds():
    from bayes_bw._validation import MAX_SEED, as_int

    assert as_int("seed", MAX_SEED - 1, minimum=0, maximum=MAX_SEED - 1) == 2**32 - 1
    with pytest.raises(ValueError, match=r"seed must be <= 4294967295, got 1180591620717411303424"):
        as_int("seed", 2**70, minimum=0, maximum=MAX_SEED - 1)
