"""The oscillator commands of the CLI: oscillator-estimate, predict, validate."""

import json

import numpy as np
import pytest

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.cli import main
from bayes_bw.force_record import ForceRecord, write_force_csv


def _estimate_file(tmp_path, params=hb.TRUTH):
    d = {"kind": "oscillator-estimate", "model": "oscillator-bw", "params": dict(params), "fixed": {},
         "stderr": {}, "start": {}, "noise_sd": 0.0, "rms_residual": 0.0, "success": True, "nfev": 0,
         "message": "", "settings": {"upsample": 20, "substeps": 1}}
    p = tmp_path / "est.json"
    p.write_text(json.dumps(d))
    return p


def test_predict_periodic_reproduces_the_steady_state(tmp_path):
    v = hb.validation_multisine()
    test = write_force_csv(v, tmp_path / "test.csv")
    out = tmp_path / "pred.csv"
    assert main(["predict", str(_estimate_file(tmp_path)), str(test), "-o", str(out), "--periodic"]) == 0
    arr = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(arr[:, 0], v.t)
    assert np.max(np.abs(arr[:, 1] - v.y)) <= 1e-9 * np.ptp(v.y)  # same system, same input


def test_validate_prints_rms_in_units_and_db(tmp_path, capsys):
    v = hb.validation_multisine()
    test = write_force_csv(v, tmp_path / "test.csv")
    wrong = dict(hb.TRUTH, mass=2.02)
    assert main(["validate", str(_estimate_file(tmp_path, wrong)), str(test), "--json",
                 "--plot", str(tmp_path / "e.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["periodic"] is True  # one whole period in the sidecar
    assert 1e-7 < out["rms"] < 1e-4
    ref = np.sqrt(np.mean(v.y**2))
    assert out["db"] == pytest.approx(20 * np.log10(out["rms"] / ref))
    assert (tmp_path / "e.png").stat().st_size > 1000


def test_oscillator_estimate_json(tmp_path, capsys):
    period, periods = 2048, 3
    fine = hb.multisine(5, period=period, upsample=hb.UPSAMPLE)
    _, y = hb.simulate_fine(np.append(np.tile(fine, periods), fine[0]))
    y = y[:-1] + hb.NOISE_SD * np.random.default_rng(6).standard_normal(period * periods)
    rec = ForceRecord(t=np.arange(period * periods) / hb.FS, u=np.tile(fine[:: hb.UPSAMPLE], periods), y=y,
                      period_samples=period)
    data = write_force_csv(rec, tmp_path / "est.csv")
    assert main(["oscillator-estimate", str(data), "--fix", "mass=2", "--json", "-o", str(tmp_path / "e.json")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["params"]) == {"mass", "damping", "stiffness", "alpha", "beta", "gamma", "n"}
    assert out["params"]["mass"] == 2.0 and "mass" not in out["stderr"]
    for k in ("alpha", "beta", "gamma", "n"):  # 4 standard errors, as in test_oscillator_fit
        assert abs(out["params"][k] - hb.TRUTH[k]) <= 4 * out["stderr"][k], k
    assert json.loads((tmp_path / "e.json").read_text())["params"] == out["params"]


@pytest.mark.parametrize("argv, message", [
    (["predict", "{est}", "{missing}", "-o", "{out}"], "data file not found"),
    (["predict", "{data}", "{data}", "-o", "{out}"], "is not valid JSON"),
    (["predict", "{est}", "{data}", "-o", "{tmp}/p.txt"], "output must end in .csv"),
    (["oscillator-estimate", "{data}", "--fix", "mass"], "--fix: expected name=value"),
    (["oscillator-estimate", "{data}", "--fix", "c=1"], "cannot fix 'c'"),
    (["oscillator-estimate", "{data}", "--model", "bw"], "invalid choice"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    rec = ForceRecord(t=np.arange(64) / 750, u=np.sin(np.arange(64.0)), y=np.zeros(64), period_samples=32)
    data = write_force_csv(rec, tmp_path / "d.csv")
    fill = dict(est=_estimate_file(tmp_path), data=data, missing=tmp_path / "no.csv", out=tmp_path / "o.csv",
                tmp=tmp_path)
    assert main([a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and message in err


def test_benchmark_data_writes_force_records(tmp_path, capsys):
    from bayes_bw import read_csv

    assert main(["benchmark-data", "-o", str(tmp_path / "b"), "--periods", "2", "--no-sweep", "--json"]) == 0
    paths = json.loads(capsys.readouterr().out)
    assert set(paths) == {"estimation", "test_multisine"}
    est = read_csv(paths["estimation"])
    assert est.n_samples == 2 * 8192 and est.period_samples == 8192 and est.truth["params"] == hb.TRUTH
    assert main(["benchmark-data", "-o", str(tmp_path / "c"), "--periods", "1"]) == 2
