"""The Noël--Schoukens records: generator, official-file loader, force-input CSV."""

import numpy as np
import pytest
from scipy import io as sio

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw import read_csv
from bayes_bw.force_record import ForceRecord, read_force_csv, write_force_csv


def test_multisine_spectrum_rms_and_exact_upsampling():
    u = hb.multisine(3)
    assert u.size == 8192
    assert np.sqrt(np.mean(u**2)) == pytest.approx(50.0, rel=1e-12)
    spec = np.abs(np.fft.rfft(u))
    f = np.fft.rfftfreq(8192, 1 / 750)
    lines = (f >= 5) & (f <= 150)
    # flat on the lines, nothing elsewhere (only rounding)
    assert np.ptp(spec[lines]) < 1e-9 * spec[lines].max()
    assert spec[~lines].max() < 1e-9 * spec[lines].max()
    fine = hb.multisine(3, upsample=20)
    np.testing.assert_allclose(fine[::20], u, atol=1e-11)  # same signal, 20 times denser


def test_sweep_rms_and_length():
    u = hb.sine_sweep(153_000)
    assert u.size == 153_000
    assert np.sqrt(np.mean(u**2)) == pytest.approx(40 / np.sqrt(2), rel=2e-3)


def test_estimation_record_periods_and_noise():
    """Period-to-period differences after the transient are pure noise: their
    sd is sqrt(2) * 8e-6; with 8192 samples its estimate has relative sd
    1/sqrt(2 * 8192) = 0.8 %, so 4 % is a 5-sigma bound."""
    rec = hb.estimation_record(0, periods=3)
    assert rec.n_samples == 3 * 8192 and rec.period_samples == 8192 and rec.n_periods == 3
    y = rec.y.reshape(3, -1)
    sd = np.std(y[2] - y[1]) / np.sqrt(2)
    assert sd == pytest.approx(8e-6, rel=0.04)
    u = rec.u.reshape(3, -1)
    np.testing.assert_array_equal(u[0], u[2])
    assert rec.truth["params"] == hb.TRUTH


def test_estimation_record_noise_is_a_stream_of_its_own():
    """The noise of record s is drawn from ``noise_stream(s)``, not from
    ``default_rng(s + 1)`` (the phases of record s + 1). Against the old
    stream: for independent noise the sample correlation of N = 8192 pairs is
    about N(0, 1/N), so |r| < 5/sqrt(N) = 0.055 fails with probability 6e-7;
    the old stream gave r = 1 exactly."""
    s = 3
    rec = hb.estimation_record(s, periods=1)
    clean = hb.estimation_record(s, periods=1, noise_sd=0.0)
    e = (rec.y - clean.y) / hb.NOISE_SD
    np.testing.assert_allclose(e, hb.noise_stream(s).standard_normal(e.size), rtol=0, atol=1e-6)
    old = np.random.default_rng(s + 1).standard_normal(e.size)
    assert abs(np.corrcoef(e, old)[0, 1]) < 5 / np.sqrt(e.size)
    assert rec.provenance["noise_seed"] == "SeedSequence(seed).spawn(1)[0]"
    explicit = hb.estimation_record(s, periods=1, noise_seed=7)
    np.testing.assert_allclose((explicit.y - clean.y) / hb.NOISE_SD,
                               np.random.default_rng(7).standard_normal(e.size), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="seed"):
        hb.noise_stream(-1)


def _write(path, **vars):
    sio.savemat(path, {k: np.asarray(v, dtype=float).reshape(1, -1) for k, v in vars.items()})


def test_load_official_reads_the_four_validation_variables(tmp_path):
    rng = np.random.default_rng(0)
    a, b, c, d = (rng.standard_normal(n) for n in (64, 64, 50, 50))
    _write(tmp_path / "uval_multisine.mat", uval_multisine=a)
    _write(tmp_path / "yval_multisine.mat", yval_multisine=b)
    _write(tmp_path / "sweep.mat", uval_sinesweep=c, yval_sinesweep=d)
    out = hb.load_official(tmp_path)
    assert set(out) == {"multisine", "sinesweep"}
    np.testing.assert_array_equal(out["multisine"].u, a)
    np.testing.assert_array_equal(out["multisine"].y, b)
    np.testing.assert_array_equal(out["sinesweep"].y, d)
    assert out["multisine"].dt == pytest.approx(1 / 750)
    assert out["multisine"].period_samples == 8192


def test_load_official_estimation_record_n_by_1(tmp_path):
    sio.savemat(tmp_path / "est.mat", {"u": np.arange(20.0).reshape(-1, 1), "y": np.ones((20, 1))})
    out = hb.load_official(tmp_path)
    assert list(out) == ["estimation"] and out["estimation"].n_samples == 20


@pytest.mark.parametrize("files, message", [
    ({"a.mat": dict(uval_multisine=np.ones(10))}, "holds 'uval_multisine' but no file"),
    ({"a.mat": dict(uval_sinesweep=np.ones(10), yval_sinesweep=np.ones(12))}, "has 10 samples but"),
    ({"a.mat": dict(other=np.ones(10))}, "no benchmark variables"),
])
def test_load_official_bad_contents(tmp_path, files, message):
    for name, vars in files.items():
        _write(tmp_path / name, **vars)
    with pytest.raises(ValueError, match=message):
        hb.load_official(tmp_path)


def test_load_official_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="benchmark directory not found"):
        hb.load_official(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no .mat files"):
        hb.load_official(tmp_path)
    (tmp_path / "junk.mat").write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(ValueError, match="junk.mat: not a readable MATLAB"):
        hb.load_official(tmp_path)
    (tmp_path / "junk.mat").unlink()
    sio.savemat(tmp_path / "m.mat", {"uval_multisine": np.ones((3, 4)), "yval_multisine": np.ones((1, 12))})
    with pytest.raises(ValueError, match=r"'uval_multisine' must be a numeric 1 x N array, got dtype float64 shape"):
        hb.load_official(tmp_path)


def test_official_cache_dir_follows_the_package_convention(monkeypatch, tmp_path):
    monkeypatch.setattr(hb.sys, "platform", "linux")
    monkeypatch.setenv("HOME", str(tmp_path))
    expected = tmp_path / ".nonlinear_benchmarks" / "BoucWen" / "BoucWenFiles" / "Test signals" / "Validation signals"
    assert hb.official_cache_dir() == expected


def test_force_csv_round_trip_and_read_csv_dispatch(tmp_path):
    t = np.arange(16) / 750
    rec = ForceRecord(t=t, u=np.sin(t * 100), y=np.cos(t * 100) * 1e-4, ydot=np.zeros(16), period_samples=8,
                      truth={"model": "oscillator-bw", "params": hb.TRUTH}, name="r")
    path = write_force_csv(rec, tmp_path / "r.csv")
    back = read_csv(path)  # recognised by its columns
    assert isinstance(back, ForceRecord)
    np.testing.assert_array_equal(back.y, rec.y)
    np.testing.assert_array_equal(back.ydot, rec.ydot)
    assert back.yddot is None and back.period_samples == 8 and back.truth["params"]["gamma"] == -1100.0


@pytest.mark.parametrize("text, message", [
    ("t,u,y,w\n0,1,2,3\n", "unknown column 'w' in a force-input record"),
    ("t,u,y\n0,1,2\n1,x,3\n", "line 3 has a non-numeric value"),
    ("t,u,y\n0,1,2\n1,nan,3\n", "line 3 has an empty, NaN or inf value"),
    ("t,u,y\n", "no data rows"),
])
def test_force_csv_bad_input(tmp_path, text, message):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_force_csv(p)


def test_dataset_from_csv_refuses_a_force_record(tmp_path):
    from bayes_bw import Dataset

    rec = ForceRecord(t=np.arange(16) / 750, u=np.ones(16), y=np.zeros(16))
    path = write_force_csv(rec, tmp_path / "f.csv")
    with pytest.raises(ValueError, match="f.csv: a force-input record"):
        Dataset.from_csv(path)
