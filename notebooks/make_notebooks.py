"""Write the tutorial notebooks (without outputs) from the cells below.

Run from the repository root: ``python notebooks/make_notebooks.py``. The
notebooks are executed by ``tests/test_notebooks.py``; they keep their chains
short so that all of them run in a few minutes on two cores. For converged
results raise ``MAX_STEPS`` (or drop it: the sampler's default stopping rule
runs to 50 autocorrelation times with R-hat <= 1.01 and ESS >= 1000).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

SETUP = """\
import warnings

import bayes_bw
from bayes_bw.exceptions import ConvergenceWarning

# short chains keep the notebook quick; they end before the stopping rule is met
warnings.simplefilter("ignore", ConvergenceWarning)
print("bayes_bw", bayes_bw.__version__)"""

NB01 = [
    ("md", """\
# 01 -- Reproducing Tables 2-4 of the paper

Section 3.4 of the reference paper identifies the present model (Eq. 6) from simulated records of the
canonical case (`c=0.05, m=0.6, alpha=1, beta=0.8, gamma=0.2, n=3`, 3 Hz harmonic input, Eq. 15 noise on
x and z) with its two-stage estimator. `bayes_bw.reproduce` re-runs those studies: each table prints the
paper's row, our one-seed row and, because the paper's row is a single noise realisation, the median
absolute relative error over several seeds.

This notebook uses 3 seeds and only the shipped estimator (`"default"`) to stay fast; the command line
`bayes-bw reproduce table2 --seeds 20` runs the full study with all three estimators."""),
    ("code", SETUP),
    ("code", """\
from bayes_bw.reproduce import PAPER_TRUTH, table2, table3, table4

SEEDS = 3
METHODS = ("default",)"""),
    ("md", """\
## Table 2 -- noise level (3 Hz; 1, 2, 5, 10 %)"""),
    ("code", """\
t2 = table2(seeds=SEEDS, methods=METHODS)
print(t2.format())"""),
    ("md", """\
## Table 3 -- excitation frequency (1, 3, 5, 7 Hz at 5 %)"""),
    ("code", """\
t3 = table3(seeds=SEEDS, methods=METHODS)
print(t3.format())"""),
    ("md", """\
## Table 4 -- initial guess of (m, n) (3 Hz at 1 %)

The paper's start `(m0, n0) = (0.8, 3)` diverges (its row has `beta = 94`). The multi-start fit keeps the
best converged fit over the eight starts."""),
    ("code", """\
t4 = table4(seeds=SEEDS, methods=METHODS)
print(t4.format())"""),
    ("md", """\
## Side by side: median error of ours against the paper's single row"""),
    ("code", """\
import pandas as pd

names = list(PAPER_TRUTH)
rows = []
for tab in (t2, t3, t4):
    for row in tab.rows:
        label = ", ".join(f"{k}={v:g}" for k, v in row["setting"].items())
        rows.append({"table": tab.name, "setting": label,
                     **{f"paper {k}": e for k, e in zip(names, row["paper_error"])},
                     **{f"ours {k}": e for k, e in zip(names, row["ours"]["default"]["median_error"])}})
df = pd.DataFrame(rows).set_index(["table", "setting"])
(100 * df).round(2)  # absolute relative error, %"""),
]

NB02 = [
    ("md", """\
# 02 -- Fitting an experiment: from a CSV to the posterior and a report

A record is a CSV file with columns `t, x, z` (time, displacement, restoring force; an optional JSON
sidecar holds units and provenance). Here we take the bundled 3 Hz record made with the Table 5
parameters, write it out as a CSV as a user would have it, and go through the whole pipeline:

1. read the CSV,
2. the two-stage estimate of Section 3.3 (`bayes_bw.estimate.estimate`),
3. the posterior of theta and the Eq. 15 noise level eps (`bayes_bw.sampler.sample`, emcee),
4. plots, the run directory, and the self-contained HTML report."""),
    ("code", SETUP),
    ("code", """\
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

from bayes_bw import load_dataset, read_csv, relative_error_Ez
from bayes_bw.estimate import estimate
from bayes_bw.plots import corner_plot, loop_plot, trace_plot
from bayes_bw.report import write_report
from bayes_bw.sampler import sample

work = Path(tempfile.mkdtemp(prefix="bayes_bw_nb02_"))
csv_path = load_dataset("table5_3hz").to_csv(work / "experiment.csv")
print(csv_path)
print(csv_path.read_text().splitlines()[:4])"""),
    ("md", "## 1. Read the record"),
    ("code", """\
data = read_csv(csv_path)
print(data.n_samples, "samples; fundamental", data.fundamental, "Hz")
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ax[0].plot(data.t, data.x, lw=0.8)
ax[0].set(xlabel="t", ylabel="x")
ax[1].plot(data.x, data.z, ".", ms=2)
ax[1].set(xlabel="x", ylabel="z")
fig.tight_layout()"""),
    ("md", "## 2. Two-stage estimate (Section 3.3)"),
    ("code", """\
est = estimate(data, model="present")
print(est.message)
print(est.params)
print(f"E_z (Eq. 16) of the estimate: {100 * est.E_z:.2f} %")"""),
    ("md", """\
## 3. Posterior

The walkers start in a ball around the estimate. `MAX_STEPS` is short here; drop it for the default
stopping rule (chain longer than 50 autocorrelation times, R-hat <= 1.01, ESS >= 1000)."""),
    ("code", """\
MAX_STEPS = 800
res = sample(data, "present", start=est, max_steps=MAX_STEPS, seed=0, progress=False)
print(res.message)
res.summary()[["mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "r_hat"]]"""),
    ("code", """\
theta = res.posterior_mean().to_array()
z_hat = res.log_posterior.simulate(theta[None, :])[0]
print(f"E_z of the posterior mean: {100 * relative_error_Ez(data.z, z_hat):.2f} %")
print("paper, Table 5 (3 Hz):", dict(zip(res.param_names, (0.0240, 0.7973, 0.8300, 0.1265, -0.0352, 5.1540))))"""),
    ("md", "## 4. Plots"),
    ("code", "loop_plot(res)"),
    ("code", "corner_plot(res)"),
    ("code", "trace_plot(res)"),
    ("md", """\
## 5. Run directory and report

`PosteriorResult.save` writes what `bayes-bw fit` writes (posterior.nc, summary.json/csv, estimate.json,
plots); `write_report` turns it into one self-contained `report.html` (plots embedded) with diagnostics in
plain language. The command line does all of this in one step:
`bayes-bw fit experiment.csv -o run`."""),
    ("code", """\
run_dir = work / "run"
files = res.save(run_dir)
report = write_report(run_dir, data=data)
print(sorted(p.name for p in run_dir.iterdir()))
print(report, f"{report.stat().st_size / 1e3:.0f} kB")"""),
]

NB03 = [
    ("md", """\
# 03 -- Model comparison: Bouc-Wen, coupled and present; single and joint fits

Part 1 fits the Bouc-Wen (Eq. 2), coupled (Eq. 5) and present (Eq. 6) models to the bundled swept-sine
record (made with the Table 6 parameters of the present model, Eq. 15 noise of 2 % on x and z) and ranks
them by E_z (Eq. 16) and by an out-of-sample log score. The paper reports E_z = 12.44 % (Bouc-Wen) against
6.41 % (present) on its experiment.

The record is non-periodic with noise on x, so `compare_models` takes the errors-in-variables likelihood
by default (as `sample` does) and ranks by approximate leave-future-out cross-validation (LFO: each sample
predicted from the posterior of the samples before it); the filter does not implement the coupled model,
which is left out with its reason. The conditional likelihood (`likelihood="conditional"`) compares all
three by PSIS-LOO; both are shown.

Part 2 asks the question behind Table 5: does *one* parameter set explain the 3, 5 and 7 Hz records
together? A joint posterior (shared theta, one noise level per record) is compared with the
per-frequency fits. These records are periodic, so every likelihood there is the conditional one."""),
    ("code", SETUP),
    ("code", """\
import matplotlib.pyplot as plt

from bayes_bw import load_dataset
from bayes_bw.compare import compare_models

MAX_STEPS = 300  # short chains; raise for converged posteriors
REFIT_STEPS = 150  # chain of each leave-future-out refit; raise with MAX_STEPS
SHORT = {"max_steps": MAX_STEPS, "max_rhat": None, "min_ess": None}
sweep = load_dataset("swept_sine_table6")
print(sweep.n_samples, "samples; truth", sweep.truth["params"])"""),
    ("md", "## Part 1 -- three models, one record"),
    ("code", """\
# likelihood="auto": errors-in-variables on this record, so the criterion is LFO and 'coupled' is left out
cmp = compare_models(sweep, models=("bw", "coupled", "present"), sample_kwargs=SHORT,
                     lfo_options={"refit_steps": REFIT_STEPS}, seed=0)
print(cmp.format())"""),
    ("code", """\
# the conditional likelihood: all three models, ranked by PSIS-LOO
cond = compare_models(sweep, models=("bw", "coupled", "present"), likelihood="conditional", sample_kwargs=SHORT,
                      seed=0)
print(cond.format())"""),
    ("code", """\
import pandas as pd

side = pd.DataFrame({
    "E_z % (conditional)": {k: 100 * f.Ez_posterior for k, f in cond.fits.items()},
    "E_z % (errors-in-variables)": {k: 100 * f.Ez_posterior for k, f in cmp.fits.items()},
    "E_z % (filter, one step ahead)": {k: 100 * f.Ez_filter for k, f in cmp.fits.items()},
})
side.round(3)"""),
    ("md", """\
**On the criteria.** Pointwise LOO treats the samples as exchangeable. The residuals of a hysteresis fit
are autocorrelated (the `residual_acf1` column), so the standard error `dse` of an `elpd` difference is too
small and LOO over-states the evidence; a gap of many `dse` is still a consistent ranking signal.
Pareto k > 0.7 (column `pareto_k_bad`) marks samples whose importance weights are unreliable. The
errors-in-variables filter's pointwise terms are one-step-ahead predictive densities, which condition on
the past: LOO on them would not be leave-one-out, but they are exactly what leave-future-out needs
(Buerkner, Gabry & Vehtari 2020). Its `dse` includes the autocorrelation time of the pointwise
differences (`dse_iid` without it); `refits` counts the posteriors refitted on a prefix of the record
where the Pareto k of the importance ratios passed 0.7. The two scores are of different data (z~ alone,
and x~ with z~) and are not comparable with each other; E_z is defined the same way in both (the
simulation along the input model of the measured x)."""),
    ("code", """\
fig, axes = plt.subplots(1, len(cond.fits), figsize=(4 * len(cond.fits), 3.5), sharey=True)
for ax, name in zip(axes, cond.fits):
    ax.plot(sweep.x, sweep.z, ".", ms=1, color="0.6", label="data")
    for label, res in (("conditional", cond), ("errors-in-variables", cmp)):
        if name in res.fits:
            post = res.fits[name].posterior
            z_hat = post.log_posterior.simulate(post.posterior_mean().to_array()[None, :])[0]
            ax.plot(sweep.x, z_hat, lw=0.5, label=f"{label}: E_z {100 * res.fits[name].Ez_posterior:.2f} %")
    ax.set_title(name)
    ax.set_xlabel("x")
    ax.legend(fontsize=7)
axes[0].set_ylabel("z")
fig.tight_layout()"""),
    ("md", """\
## Part 2 -- one parameter set for 3, 5 and 7 Hz?

Per-frequency posteriors first, then the joint posterior (`bayes_bw.joint.sample_joint`). A theta that
serves all records keeps each record's E_z near its per-frequency value and each `eps_d` near that
record's noise level; a misfit inflates both."""),
    ("code", """\
from bayes_bw import relative_error_Ez
from bayes_bw.joint import sample_joint
from bayes_bw.sampler import sample

records = [load_dataset(f"table5_{f}hz") for f in (3, 5, 7)]
single = {}
for rec in records:
    res = sample(rec, "present", max_steps=MAX_STEPS, max_rhat=None, min_ess=None, seed=0, progress=False)
    th = res.posterior_mean().to_array()
    single[rec.name] = (res, relative_error_Ez(rec.z, res.log_posterior.simulate(th[None, :])[0]))
joint = sample_joint(records, "present", max_steps=2 * MAX_STEPS, max_rhat=None, min_ess=None, seed=0)
print(joint.message)
joint.summary()[["mean", "sd", "hdi_low", "hdi_high", "r_hat"]]"""),
    ("code", """\
import pandas as pd

names = list(joint.log_posterior.param_names)
ez_joint = joint.E_z()
rows = {}
for rec in records:
    res, ez = single[rec.name]
    s = res.summary()
    rows[f"{rec.name} alone"] = {**{k: s.loc[k, "mean"] for k in names}, "eps": s.loc["eps", "mean"],
                                 "E_z %": 100 * ez}
js = joint.summary()
for rec in records:
    rows[f"{rec.name} joint"] = {**{k: js.loc[k, "mean"] for k in names}, "eps": js.loc[f"eps_{rec.name}", "mean"],
                                 "E_z %": 100 * ez_joint[rec.name]}
pd.DataFrame(rows).T.round(4)"""),
    ("md", """\
Read the table: when the joint rows have E_z well above the per-frequency rows (which sit at the noise
level of about 2 %), or a joint `eps_d` far above the per-frequency `eps`, no single parameter set
explains the three frequencies -- the finding of Table 5. Under such a misfit the multiplicative noise
model of Eq. 15 lets one record's `eps_d` grow until that record is treated as noise (it can reach the
upper prior bound, 1.0): read `eps_d` as a misfit indicator, not as a noise estimate. The joint chain here
is short; its R-hat shows whether the walkers agree."""),
]

NB04 = [
    ("md", """\
# 04 -- Sensitivity to the initial m: the two-stage estimator versus the posterior

Table 4 of the paper starts the two-stage estimator from eight initial guesses `(m0, n0)` on the 3 Hz,
1 % noise record; from `(0.8, 3)` its Levenberg-Marquardt stage ended at beta = 94, gamma = -94, n = 46.
`bayes_bw.sensitivity.initial_m_sensitivity` repeats the study with the paper's two stages (`paper`) and
the shipped estimator (`refined`), and carries it on to the posterior: a chain started from each
estimate, compared across starts."""),
    ("code", SETUP),
    ("code", """\
from bayes_bw import load_dataset
from bayes_bw.estimate import TABLE4_GRID
from bayes_bw.reproduce import PAPER_TABLE4
from bayes_bw.sensitivity import initial_m_sensitivity, sensitivity_plot

data = load_dataset("harmonic_3hz_1pct")
names = list(data.truth["params"])
print(data.n_samples, "samples; truth", data.truth)"""),
    ("md", """\
## Levenberg-Marquardt from every start of Table 4 (estimates only)"""),
    ("code", """\
est_only = initial_m_sensitivity(data, grid=TABLE4_GRID, m0_extra=(0.9, 1.0), posterior_from=())
tab = est_only.table()
cols = ["m0", "n0"] + [f"{mode}_{k}" for mode in ("paper", "refined") for k in ("m", "beta", "n")]
cols += ["paper_converged", "refined_converged", "paper_E_z", "refined_E_z"]
side = tab[cols].copy()
side["paper table 4 (m, beta, n)"] = [
    str(tuple(PAPER_TABLE4[(m0, n0)][i] for i in (1, 3, 5))) if (m0, n0) in PAPER_TABLE4 else "--"
    for m0, n0 in zip(tab.m0, tab.n0)]
side"""),
    ("md", """\
## The posterior from several starts

Short chains (`MAX_STEPS`) from the paper-mode estimate of three starts, including `(0.8, 3)` (the paper's
failure) and `m0 = 1`. A failed estimate starts the walkers from prior draws. The agreement line gives
the largest standardised difference of posterior means across starts and the R-hat of the starts."""),
    ("code", """\
MAX_STEPS = 500
post = initial_m_sensitivity(data, grid=[(0.6, 1.0), (0.8, 3.0)], m0_extra=(1.0,), posterior_from=("paper",),
                             sample_kwargs={"max_steps": MAX_STEPS, "max_rhat": None, "min_ess": None})
print(post.format())"""),
    ("code", "sensitivity_plot(post)"),
    ("md", """\
Read the outputs: the Levenberg-Marquardt result can depend on the start and on the estimator, and the
estimates of the two modes differ by more than their scatter across starts; the posteriors started
from different points agree within their standard deviations (up to the Monte Carlo error of these
short chains). The command line runs the full study: `bayes-bw sensitivity --help`."""),
]
NB05 = [
    ("md", """\
# 05 -- The Noël--Schoukens hysteretic benchmark

The field's reference dataset for hysteresis identification (Noël and Schoukens, 2016) is a force-driven
Bouc--Wen oscillator, `mass yddot + damping ydot + stiffness y + z = u` with z from Eq. 2, sampled at 750 Hz:
`mass = 2, damping = 10, stiffness = 5e4, alpha = 5e4, beta = 800, gamma = -1100, n = 1` in this package's
notation. Only the force u and the displacement y are measured.

This notebook makes the benchmark's records with bayes_bw's own simulator from the public description
(as the benchmark intends: a random-phase multisine 5--150 Hz, rms 50 N, 8192 samples per period, simulated
at 15 kHz and decimated; output noise sd 8e-6 m), fits `oscillator-bw` by output error, and predicts the
two test records. The official `.mat` files can be loaded with `bayes_bw.hysteretic_benchmark.load_official`."""),
    ("code", """\
import matplotlib.pyplot as plt
import numpy as np

import bayes_bw
from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.models import get_oscillator
from bayes_bw.oscillator_fit import fit_oscillator, predict, rms_error

print("bayes_bw", bayes_bw.__version__)"""),
    ("md", """\
## The records

Estimation: 5 periods from rest (the first holds the transient) with noise. Tests: one period of the
periodic steady state under another multisine of the same class, and a 40 N sine sweep (153,000 samples)."""),
    ("code", """\
est = hb.estimation_record(seed=0, periods=5)
test_ms = hb.validation_multisine(seed=11)
test_sw = hb.validation_sweep()
for r in (est, test_ms, test_sw):
    print(r, f"rms u {np.sqrt(np.mean(r.u**2)):.1f} N, rms y {np.sqrt(np.mean(r.y**2)):.3g} m")

f = np.fft.rfftfreq(hb.PERIOD, est.dt)
fig, ax = plt.subplots(1, 2, figsize=(10, 3))
ax[0].plot(est.t, est.y, lw=0.3)
ax[0].set(xlabel="t [s]", ylabel="y [m]", title="estimation record")
ax[1].semilogy(f, np.abs(np.fft.rfft(est.u[-hb.PERIOD:])), lw=0.5)
ax[1].set(xlabel="f [Hz]", ylabel="|U|", title="input spectrum (last period)")
fig.tight_layout()"""),
    ("md", """\
## The fit

An equation-error start from the period average (Fourier derivatives, variable projection over
mass/damping/stiffness with the Bouc--Wen terms solved linearly at `n = 1`), then output error on y over the
whole record with all seven parameters free. The standard errors come from the noise sd (estimated from the
period-to-period differences) and the Jacobian at the optimum."""),
    ("code", """\
fit = fit_oscillator(est, "oscillator-bw")
print(fit.message, "| rms residual", f"{fit.rms_residual:.3g}", "| noise sd", f"{fit.noise_sd:.3g}")
print(f"{'':10}{'truth':>12}{'start':>12}{'estimate':>12}{'se':>10}{'error':>9}")
for k, v in fit.params.items():
    print(f"{k:10}{hb.TRUTH[k]:>12.6g}{fit.start[k]:>12.6g}{v:>12.6g}{fit.stderr[k]:>10.3g}"
          f"{v / hb.TRUTH[k] - 1:>9.2%}")"""),
    ("md", """\
## Test errors

The multisine test is predicted as a periodic steady state from its one period; the sweep from rest (its input
interpolated band-limited between the 750 Hz samples). Published black-box results on the official multisine
test: PNLSS about 1.2e-5 m rms, dynoNet 4.5e-5 m. (Our records come from our own simulator, so these numbers
measure the fit, not a match to the official files.)"""),
    ("code", """\
y_ms = predict(fit, test_ms.u, test_ms.dt, periodic=True)
y_sw = predict(fit, test_sw.u, test_sw.dt)
for name, y, rec in (("multisine", y_ms, test_ms), ("sweep", y_sw, test_sw)):
    rms, db = rms_error(y, rec.y)
    print(f"{name:10} rms error {rms:.3g} m ({db:.1f} dB)")

fig, ax = plt.subplots(1, 2, figsize=(10, 3))
ax[0].plot(test_ms.t, y_ms - test_ms.y, lw=0.4)
ax[0].set(xlabel="t [s]", ylabel="error [m]", title="test multisine")
ax[1].plot(test_sw.t, y_sw - test_sw.y, lw=0.2)
ax[1].set(xlabel="t [s]", title="sine sweep")
fig.tight_layout()"""),
    ("md", """\
## The hysteresis loop

The fitted model's restoring force z against y on the test multisine (one period of the steady state)."""),
    ("code", """\
osc = get_oscillator("oscillator-bw")
sim = osc.simulate(fit.params, np.tile(test_ms.u, 3), test_ms.dt, interpolation="fourier")
last = slice(-hb.PERIOD, None)
plt.figure(figsize=(4, 3.5))
plt.plot(sim.y[last], sim.z[last], lw=0.2)
plt.xlabel("y [m]")
plt.ylabel("z [N]")
plt.tight_layout()"""),
    ("md", """\
## The official files

`load_official()` reads the validation files from the cache directory of the `nonlinear-benchmarks` package
if it is there (bayes_bw downloads nothing), or from a directory you name."""),
    ("code", """\
cache = hb.official_cache_dir()
if cache.is_dir():
    official = hb.load_official(cache)
    for name, rec in official.items():
        periodic = name == "multisine"
        y = predict(fit, rec.u, rec.dt, periodic=periodic)
        print(name, "official test rms error %.3g m (%.1f dB)" % rms_error(y, rec.y))
else:
    print("no official files at", cache)"""),
]

NOTEBOOKS = {
    "01_reproduce_paper": NB01,
    "02_fit_an_experiment": NB02,
    "03_model_comparison": NB03,
    "04_initial_m_sensitivity": NB04,
    "05_hysteretic_benchmark": NB05,
}


def build(cells) -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    nb.cells = [new_markdown_cell(src) if kind == "md" else new_code_cell(src) for kind, src in cells]
    for i, cell in enumerate(nb.cells):  # stable ids: regenerating gives identical files
        cell["id"] = f"cell-{i:02d}"
    return nb


def main() -> None:
    for name, cells in NOTEBOOKS.items():
        nb = build(cells)
        nbformat.validate(nb)
        path = HERE / f"{name}.ipynb"
        nbformat.write(nb, path)
        print(path)


if __name__ == "__main__":
    main()
