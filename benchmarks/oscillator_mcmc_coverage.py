"""Coverage of the oscillator posterior's MCMC intervals and predictive band on Noël--Schoukens records.

Run: ``nice -n 10 python benchmarks/oscillator_mcmc_coverage.py [--seeds ...] [--periods 1]
[--sampler package|imh|emcee] [--walkers 16] [-o FILE]``; ``--summarize FILE ...`` merges the
per-process files of a study into ``-o`` with its summaries.

The study of record (pre-registered, written before any of its records was run)
------------------------------------------------------------------------------
``--sampler package``: :func:`bayes_bw.oscillator_posterior.sample_oscillator_posterior`,
what ``bayes-bw fit DATA --model oscillator-bw -o RUN`` runs (additive noise with
sigma sampled, the default independence + DE moves), under the package's
stopping rule with ``walkers=16, check_every=25, max_rhat=1.02`` (n_tau 50,
tau settled to 5 %, bulk ESS >= 1000: the defaults), ``max_steps=2000``, on
**one-period** records (8192 samples from rest, the transient included: the
model's response from rest is exact for them), because two periods would not
fit the CPU budget on the shared machine (a two-period record took 233 s of
CPU to the rule with R-hat 1.01). The records are new, with the noise stream
of ``estimation_record`` made independent:

* **the count of record: seeds 1000--1019 (20 records)**, reported in full;
* an extension, seeds 1020--1039, run after them in seed order as the CPU
  budget and the clock allow (which records get done depends on the time
  only, never on results), reported separately and together with the 20.

The records run in two processes (seeds 1000--1009 then 1020--1029; 1010--1019
then 1030--1039), each with its own file, merged by ``--summarize`` into
``results/oscillator_posterior_coverage.jsonl``. (At a load average of 30
each process got about 0.1 core, so two more were started 16 minutes in,
before any record had finished, on seeds 1009 down to 1005 and 1019 down to
1015, and two more 36 minutes in on seeds 1004, 1003 and 1014, 1013; a seed
run twice gives the same line, the runs being seeded.)

The earlier study (``results/oscillator_mcmc_coverage.jsonl``, seeds 0--19,
two periods, ``--sampler imh``, noise from the old stream) is described below.

For each seed s = 0 .. records-1:

1. an estimation record (:func:`bayes_bw.hysteretic_benchmark.estimation_record`:
   multisine phases from s, noise sd 8e-6 m from s + 1, ``periods`` periods
   of 8192 samples from rest) is fitted with
   :func:`bayes_bw.oscillator_fit.fit_oscillator` (all seven parameters free,
   the equation-error start; a one-period record, which has no period
   average, starts from the truth perturbed by 3 % normal errors). With two
   periods the fit's noise sd is the rms residual (the period-to-period
   estimate needs two periods after the transient one);
2. the posterior -- :class:`bayes_bw.oscillator_posterior.OscillatorLogPosterior`,
   the target of :func:`~bayes_bw.oscillator_posterior.sample_oscillator`:
   additive white noise of the fit's noise sd, uniform prior on the model's
   bounds, every simulation from rest at the fit's settings (``fourier``, 20
   steps per sample) -- is sampled with ``--sampler``:

   * ``imh`` (default): independence Metropolis--Hastings (:func:`sample_imh`),
     ``walkers`` independent chains, proposal a multivariate t (10 degrees of
     freedom) on the fit's Laplace approximation; one batched simulation of
     all chains' proposals per step;
   * ``emcee``: :func:`~bayes_bw.oscillator_posterior.sample_oscillator`
     (``walkers`` walkers from the Laplace ball, DE and snooker moves).

   The first ``burn`` steps are dropped. Why IMH by default: the posterior
   is close to its Laplace approximation (posterior sd within a few % of the
   fit's standard errors), so an independence proposal on it is accepted
   most of the time and the chains are nearly uncorrelated, while emcee's
   ensemble moves need a few tens of steps per independent draw. Measured on
   seed 0 (one period, load 13--15 on 2 cores): ``sample_oscillator`` with 16
   walkers and 260 steps (burn 40) took 396 s and gave bulk ESS 80--117 and
   R-hat 1.12--1.16, short of ESS 200 and R-hat 1.05; twenty such records
   at ESS 200 would take several hours on this machine. IMH gave bulk ESS
   275--400 from 40 steps of 16 chains (acceptance 0.75--0.83) on the 20
   two-period records of the committed results;
3. the 50 % and 90 % central (equal-tailed) intervals and the 90 % HDI (the
   shortest interval holding 90 % of the kept draws) of alpha, beta, gamma,
   n, mass, damping, stiffness are checked against the truth; the coverage
   counts use the central intervals;
4. the chain's integrated autocorrelation time per coordinate
   (:func:`bayes_bw.diagnostics.integrated_time` on the kept steps), the bulk
   ESS and split R-hat (:func:`bayes_bw.diagnostics.ess_rhat`, walkers as
   chains) and ``n / tau`` (kept draws over tau). A record is **flagged**
   (``converged: false``) when any coordinate has ESS < 200 (the smaller of
   the bulk ESS and ``n / tau``) or R-hat > 1.05; the summary gives the
   coverage counts over all records and over the unflagged ones;
5. the posterior-predictive band on the test multisine
   (:func:`bayes_bw.hysteretic_benchmark.validation_multisine`, seed 11, one
   period of the periodic steady state): ``draws`` (100) kept draws, each
   simulated at the periodic steady state (``ss_periods`` = 2 periods from
   rest in one batched call, the last one kept: the viscous damping alone
   shrinks the transient by ``exp(-damping T / (2 mass)) = exp(-27)`` per
   period of T = 10.9 s; the change to a third period, for the first two
   draws, relative to the range of y, is recorded as ``ss_next_period_change``),
   plus 10 draws each of white noise of the fit's noise sd; the 90 % band is
   the 5 % and 95 % quantiles of those 1000 values at each sample. Recorded:
   the fraction of the *noisy* test output (the noise-free test record plus
   white noise of sd 8e-6 m seeded 10000 + s) inside the band, and the rms
   error of the posterior-mean prediction (the mean of the 100 simulated
   draws) against the noise-free test output.

One JSON line per record (resumable: seeds already in the output with the
same settings are skipped), then a summary line (``"summary": true``)
rewritten at the end of the file on every run. Per-record wall times are
in each line with the 1-minute load average at its end.

Binomial bands for the coverage counts
--------------------------------------
If the intervals had exactly their nominal coverage p and the records were
independent, the number X of the 20 records whose interval covers the truth
would be Binomial(20, p). For p = 0.9: P(X >= 16) = 0.957 (so the issue's
">= 80 % of 20" fails with probability 0.043 even for exact intervals),
P(X >= 15) = 0.989, and the central 95 % band (the largest a with
P(X < a) <= 0.025, the smallest b with P(X > b) <= 0.025) is [15, 20]:
P(X <= 14) = 0.011, P(X <= 15) = 0.043. A count of 14 or fewer is evidence
(one-sided p = 0.011) of under-coverage. P(X = 20) = 0.12, P(X >= 19) = 0.39. For the 50 % intervals,
Binomial(20, 0.5): the 95 % band is [6, 14] (P(X <= 5) = 0.021,
P(X <= 6) = 0.058). The four hysteresis parameters' counts are not
independent of each other (alpha, beta, gamma, n are correlated in the
posterior and share one record), so they are four looks at one set of 20
records, not 80 trials.

The predictive band's coverage of one record's 8192 noisy test samples: with
the band exact and the noise independent of the band, the fraction inside is
Binomial(8192, 0.9) / 8192, sd sqrt(0.09 / 8192) = 0.0033. The band here is
the [5 %, 95 %] sample quantile of 1000 values, whose expected coverage of a
new draw from the same distribution is (949.05 + 1 - 50.95) / 1001 = 0.898
(linear interpolation between order statistics; with 100 values it would
be 0.882). Averaged over 20 records the sd of the mean fraction is about
0.0033 / sqrt(20) = 0.0008 plus the record-to-record spread of the quantile
estimates.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw._io import write_text_atomic
from bayes_bw.diagnostics import ess_rhat, integrated_time
from bayes_bw.models.oscillator import get_oscillator
from bayes_bw.oscillator_fit import fit_oscillator, rms_error
from bayes_bw.oscillator_posterior import (
    OscillatorChain,
    OscillatorLogPosterior,
    sample_oscillator,
    sample_oscillator_posterior,
)

NAMES = ("alpha", "beta", "gamma", "n", "mass", "damping", "stiffness")
HYST = ("alpha", "beta", "gamma", "n")
MIN_ESS = 200
MAX_RHAT = 1.05
TEST_SEED = 11
TEST_NOISE_SEED = 10_000
NOISE_PER_DRAW = 10
T_DOF = 10
START_SEED = 20_000
START_REL = 0.03


def hdi(x, level):
    """The shortest interval holding ``level`` of the sorted values ``x``."""
    x = np.sort(np.asarray(x, dtype=float))
    k = int(math.ceil(level * x.size))
    widths = x[k - 1:] - x[: x.size - k + 1]
    i = int(np.argmin(widths))
    return float(x[i]), float(x[i + k - 1])


def steady_state_batch(osc, rows, u_period, dt, sim_kw, periods):
    """Periodic steady state of each parameter row: ``periods`` periods from rest in one batched call.

    Returns the last period, shape ``(len(rows), len(u_period))``, and per row
    the largest change of y from the period before relative to its range.
    """
    n = u_period.size
    y = osc.simulate_batch(rows, np.tile(u_period, periods), dt, **sim_kw)
    last, before = y[:, -n:], y[:, -2 * n:-n]
    change = np.max(np.abs(last - before), axis=1) / np.ptp(last, axis=1)
    return last, change


def predictive(fit, chain, burn, test, noisy, n_draws, ss_periods, seed):
    """The 90 % posterior-predictive band on the test multisine, its coverage and the mean prediction's error."""
    osc = get_oscillator(fit.model)
    draws = chain.draws(burn)
    rng = np.random.default_rng(seed)
    pick = rng.choice(draws.shape[0], size=n_draws, replace=False)
    rows = np.empty((n_draws, osc.n_params))
    for j, k in enumerate(osc.param_names):
        rows[:, j] = draws[pick, chain.names.index(k)] if k in chain.names else fit.fixed[k]
    sim_kw = {k: fit.settings[k] for k in ("interpolation", "upsample", "substeps") if k in fit.settings}
    sim_kw["interpolation"] = "fourier"  # one period of a periodic input: its band-limited interpolant
    ys, _ = steady_state_batch(osc, rows, test.u, test.dt, sim_kw, ss_periods)
    # the last period against the next one, for the first two draws
    _, change = steady_state_batch(osc, rows[:2], test.u, test.dt, sim_kw, ss_periods + 1)
    finite = np.all(np.isfinite(ys), axis=1)
    ys = ys[finite]
    # the noise of the likelihood: each draw's own sigma when it was sampled, else the fit's sd
    sd = draws[pick, chain.names.index("sigma")][finite][:, None] if "sigma" in chain.names else fit.noise_sd
    eps = sd * rng.standard_normal((NOISE_PER_DRAW,) + ys.shape)
    lo, hi = np.quantile((ys[None] + eps).reshape(-1, ys.shape[1]), [0.05, 0.95], axis=0)
    inside = (noisy >= lo) & (noisy <= hi)
    mean = ys.mean(axis=0)
    rms, db = rms_error(mean, test.y)
    return {"draws": int(finite.sum()), "nonfinite": int((~finite).sum()), "ss_periods": ss_periods,
            "ss_next_period_change": float(np.max(change)),
            "coverage90_noisy": float(inside.mean()),
            "band_half_width_mean": float(np.mean(hi - lo) / 2),
            "rms_mean_pred": rms, "db_mean_pred": db,
            "rms_mean_pred_vs_noisy": rms_error(mean, noisy)[0],
            "param_sd_of_pred_rms": float(np.sqrt(np.mean(ys.var(axis=0))))}


def chain_diagnostics(chain, burn):
    kept = chain.chain[burn:]  # (steps, walkers, k)
    tau = integrated_time(kept)
    ess, rhat = ess_rhat(np.swapaxes(kept, 0, 1))
    n = kept.shape[0] * kept.shape[1]
    ess_tau = n / tau
    ess_min = np.minimum(ess, ess_tau)
    flags = []
    for k, e, r in zip(chain.names, ess_min, rhat):
        if not e >= MIN_ESS:
            flags.append(f"{k}: ESS {e:.0f} < {MIN_ESS}")
        if not r <= MAX_RHAT:
            flags.append(f"{k}: R-hat {r:.3f} > {MAX_RHAT}")
    return {"tau": dict(zip(chain.names, map(float, tau))), "ess_bulk": dict(zip(chain.names, map(float, ess))),
            "ess_tau": dict(zip(chain.names, map(float, ess_tau))), "rhat": dict(zip(chain.names, map(float, rhat))),
            "kept_steps": int(kept.shape[0]), "steps_over_tau_max": float(kept.shape[0] / np.max(tau)),
            "converged": not flags, "flags": flags}


def intervals(chain, burn):
    out = {}
    draws = chain.draws(burn)
    for k in NAMES:
        if k not in chain.names:
            continue
        t = hb.TRUTH[k]
        c90 = chain.interval(k, 0.9, burn)
        c50 = chain.interval(k, 0.5, burn)
        h90 = hdi(draws[:, chain.names.index(k)], 0.9)
        col = draws[:, chain.names.index(k)]
        out[k] = {"mean": float(col.mean()), "sd": float(col.std(ddof=1)), "central90": c90, "central50": c50,
                  "hdi90": h90, "covered90": c90[0] <= t <= c90[1], "covered50": c50[0] <= t <= c50[1],
                  "covered_hdi90": h90[0] <= t <= h90[1], "rel_error_mean": float(col.mean() / t - 1)}
    return out


def log_posterior(record, fit):
    """The target of :func:`~bayes_bw.oscillator_posterior.sample_oscillator`, built the same way."""
    osc = get_oscillator(fit.model)
    bounds = dict(osc.default_bounds)
    sim_kw = {k: fit.settings[k] for k in ("interpolation", "upsample", "substeps") if k in fit.settings}
    return OscillatorLogPosterior(record, osc, tuple(fit.stderr), fit.fixed, bounds, fit.noise_sd, sim_kw)


def sample_imh(record, fit, *, chains, steps, seed):
    """Independence Metropolis--Hastings: ``chains`` independent chains, one batched posterior call per step.

    Proposal: multivariate Student t (``T_DOF`` degrees of freedom) centred on
    the fit with scale matrix its covariance (so the proposal's covariance is
    ``T_DOF / (T_DOF - 2) = 1.25`` times the Laplace one, with heavier tails);
    each chain starts from a proposal draw. A proposal is accepted with
    probability ``min(1, w(new) / w(old))``, ``w = posterior / proposal``.
    """
    logp = log_posterior(record, fit)
    rng = np.random.default_rng(seed)
    mean = np.array([fit.params[k] for k in logp.free])
    cov = np.asarray(fit.covariance)
    L = np.linalg.cholesky(cov)
    Linv = np.linalg.inv(L)
    d = mean.size

    def propose(m):
        z = rng.standard_normal((m, d))
        g = rng.chisquare(T_DOF, size=m) / T_DOF
        x = mean + (z @ L.T) / np.sqrt(g)[:, None]
        q = (Linv @ (x - mean).T).T
        logq = -0.5 * (T_DOF + d) * np.log1p(np.sum(q * q, axis=1) / T_DOF)
        return x, logq

    x, lq = propose(chains)
    lp = logp(x)
    out = np.empty((steps, chains, d))
    lps = np.empty((steps, chains))
    accepted = 0
    for i in range(steps):
        y, lqy = propose(chains)
        lpy = logp(y)
        with np.errstate(invalid="ignore"):
            log_ratio = (lpy - lqy) - (lp - lq)
        take = np.log(rng.uniform(size=chains)) < np.where(np.isfinite(log_ratio), log_ratio, -np.inf)
        x[take], lq[take], lp[take] = y[take], lqy[take], lpy[take]
        accepted += int(take.sum())
        out[i], lps[i] = x, lp
    return OscillatorChain(names=logp.free, chain=out, log_prob=lps, acceptance=accepted / (steps * chains))


def sample_package(record, fit, args, seed):
    """:func:`~bayes_bw.oscillator_posterior.sample_oscillator_posterior` (``bayes-bw fit``'s sampler) under its
    stopping rule; the kept draws (burn-in removed, thinned) as an :class:`OscillatorChain`, and the run."""
    res = sample_oscillator_posterior(record, fit, walkers=args.walkers, max_steps=args.max_steps, seed=seed,
                                      check_every=args.check_every, max_rhat=args.max_rhat, min_ess=args.min_ess)
    kept = np.swapaxes(res.draws, 0, 1)  # (draws, walkers, k)
    lp = np.asarray(res.idata.sample_stats["lp"].values).T
    chain = OscillatorChain(names=tuple(res.names), chain=kept, log_prob=lp,
                            acceptance=float(np.mean(res.acceptance)))
    return chain, res


def rough_start(seed):
    """A start for a one-period record: the truth, each parameter off by 3 % times a standard normal draw."""
    z = np.random.default_rng(START_SEED + seed).standard_normal(len(NAMES))
    return {k: hb.TRUTH[k] * (1 + START_REL * zk) for k, zk in zip(NAMES, z)}


def one_record(seed, args, test):
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    rec = hb.estimation_record(seed, periods=args.periods)
    fit = fit_oscillator(rec, start=None if args.periods >= 2 else rough_start(seed))
    t_fit = time.perf_counter() - t0
    c0 = time.process_time()
    cpu_fit = c0 - cpu0
    run = {}
    burn = args.burn
    if args.sampler == "package":
        chain, res = sample_package(rec, fit, args, seed)
        burn = 0
        run = {"converged": bool(res.converged), "message": res.message, "n_steps": int(res.n_steps),
               "burn": int(res.burn), "thin": int(res.thin), "tau": [float(v) for v in res.tau],
               "moves": res.idata.posterior.attrs.get("moves")}
        if "sigma" in chain.names:
            col = chain.draws()[:, chain.names.index("sigma")]
            run["sigma"] = {"mean": float(col.mean()), "sd": float(col.std(ddof=1)),
                            "central90": [float(v) for v in np.quantile(col, [0.05, 0.95])],
                            "covered90": bool(np.quantile(col, 0.05) <= hb.NOISE_SD <= np.quantile(col, 0.95))}
    elif args.sampler == "imh":
        chain = sample_imh(rec, fit, chains=args.walkers, steps=args.steps, seed=seed)
    else:
        chain = sample_oscillator(rec, fit, walkers=args.walkers, steps=args.steps, seed=seed)
    t_mcmc = time.perf_counter() - t0 - t_fit
    cpu_mcmc = time.process_time() - c0
    noisy = test.y + hb.NOISE_SD * np.random.default_rng(TEST_NOISE_SEED + seed).standard_normal(test.y.size)
    pred = predictive(fit, chain, burn, test, noisy, args.draws, args.ss_periods, seed)
    t_all = time.perf_counter() - t0
    return {"seed": seed, "settings": settings_of(args), "fit_success": fit.success, "fit_nfev": fit.nfev,
            "noise_sd": fit.noise_sd, "acceptance": chain.acceptance, "run": run,
            "seconds": {"fit": round(t_fit, 1), "mcmc": round(t_mcmc, 1),
                        "predictive": round(t_all - t_fit - t_mcmc, 1), "total": round(t_all, 1)},
            "cpu_seconds": {"fit": round(cpu_fit, 1), "mcmc": round(cpu_mcmc, 1),
                            "total": round(time.process_time() - cpu0, 1)},
            "load_avg_1min": os.getloadavg()[0],
            "fit_params": fit.params, "fit_start": fit.start, "fit_stderr": fit.stderr,
            "params": intervals(chain, burn), "chain": chain_diagnostics(chain, burn), "predictive": pred}


def settings_of(args):
    if args.sampler == "package":
        return {"sampler": "package", "periods": args.periods, "walkers": args.walkers, "max_steps": args.max_steps,
                "check_every": args.check_every, "max_rhat": args.max_rhat, "min_ess": args.min_ess,
                "draws": args.draws, "ss_periods": args.ss_periods, "noise_stream": "spawn"}
    return {"sampler": args.sampler, "periods": args.periods, "walkers": args.walkers, "steps": args.steps,
            "burn": args.burn, "draws": args.draws, "ss_periods": args.ss_periods}


def summarize(rows):
    conv = [r for r in rows if r["chain"]["converged"]]

    def count(rs, key):
        return {k: sum(bool(r["params"][k][key]) for r in rs) for k in NAMES}

    pc = [r["predictive"]["coverage90_noisy"] for r in rows]
    rms = [r["predictive"]["rms_mean_pred"] for r in rows]
    return {"summary": True, "records": len(rows), "settings": rows[0]["settings"] if rows else None,
            "flagged": [{"seed": r["seed"], "flags": r["chain"]["flags"]} for r in rows if not r["chain"]["converged"]],
            "covered90": count(rows, "covered90"), "covered50": count(rows, "covered50"),
            "covered_hdi90": count(rows, "covered_hdi90"),
            "unflagged_records": len(conv), "covered90_unflagged": count(conv, "covered90"),
            "covered50_unflagged": count(conv, "covered50"),
            "binomial_20_0.9": {"P(X>=16)": 0.957, "band95": [15, 20]},
            "binomial_20_0.5": {"band95": [6, 14]},
            "predictive_coverage90_noisy": {"mean": float(np.mean(pc)), "min": float(np.min(pc)),
                                            "max": float(np.max(pc))},
            "rms_mean_pred": {"median": float(np.median(rms)), "max": float(np.max(rms))},
            "tau_max": max(max(r["chain"]["tau"].values()) for r in rows),
            "ess_min": min(min(min(r["chain"]["ess_bulk"].values()), min(r["chain"]["ess_tau"].values()))
                           for r in rows),
            "rhat_max": max(max(r["chain"]["rhat"].values()) for r in rows),
            "seconds_per_record": {"median": float(np.median([r["seconds"]["total"] for r in rows])),
                                   "total": float(sum(r["seconds"]["total"] for r in rows))}}


def binomial_band(n, p, level=0.95):
    """The central ``level`` band [a, b] of Binomial(n, p): the largest a with P(X < a) <= (1 - level)/2 and
    the smallest b with P(X > b) <= (1 - level)/2."""
    from scipy import stats

    q = (1 - level) / 2
    a = int(stats.binom.ppf(q, n, p))
    if stats.binom.cdf(a, n, p) <= q:
        a += 1
    b = int(stats.binom.isf(q, n, p))
    return [a, b]


def z_stats(rows):
    """Mean and rms over records of z = (posterior mean - truth) / posterior sd, per parameter."""
    out = {}
    for k in NAMES:
        z = np.array([(r["params"][k]["mean"] - hb.TRUTH[k]) / r["params"][k]["sd"] for r in rows])
        out[k] = {"mean": float(z.mean()), "rms": float(np.sqrt(np.mean(z * z)))}
    return out


def write_summaries(out, files, want, primary):
    """Every record of ``files`` with the settings ``want`` into ``out``, then two summary lines: the
    pre-registered seeds ``primary`` (all must be there) and every record."""
    rows = {}
    for f in files:
        for line in f.read_text().splitlines():
            r = json.loads(line)
            if not r.get("summary") and r["settings"] == want:
                rows[r["seed"]] = r
    missing = [s for s in primary if s not in rows]
    allrows = [rows[s] for s in sorted(rows)]
    lines = [json.dumps(r) for r in allrows]
    for label, rs in (("pre-registered", [rows[s] for s in primary if s in rows]), ("all", allrows)):
        if not rs:
            continue
        summ = summarize(rs)
        n = len(rs)
        summ.update({"set": label, "seeds": [r["seed"] for r in rs], "missing": missing if label != "all" else [],
                     "binomial_band95_0.9": binomial_band(n, 0.9), "binomial_band95_0.5": binomial_band(n, 0.5),
                     "z": z_stats(rs),
                     "sigma_covered90": sum(bool(r["run"].get("sigma", {}).get("covered90")) for r in rs),
                     "rule_converged": sum(bool(r["run"].get("converged")) for r in rs),
                     "cpu_seconds_total": float(sum(r["cpu_seconds"]["total"] for r in rs))})
        for key in ("binomial_20_0.9", "binomial_20_0.5"):
            summ.pop(key, None)
        lines.append(json.dumps(summ))
    write_text_atomic(out, "\n".join(lines) + "\n")
    for ln in lines[len(allrows):]:
        print(ln)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--first", type=int, default=0, help="first seed")
    ap.add_argument("--seeds", type=int, nargs="*", default=None, help="these seeds, in this order")
    ap.add_argument("--sampler", choices=("package", "imh", "emcee"), default="package")
    ap.add_argument("--max-steps", type=int, default=2000, help="package sampler: the stopping rule's max_steps")
    ap.add_argument("--check-every", type=int, default=25, help="package sampler: steps between checks")
    ap.add_argument("--max-rhat", type=float, default=1.02, help="package sampler: the rule's R-hat bound")
    ap.add_argument("--min-ess", type=float, default=1000.0, help="package sampler: the rule's bulk ESS target")
    ap.add_argument("--summarize", nargs="*", default=None,
                    help="only write the summary of the records with these settings in -o and these files")
    ap.add_argument("--periods", type=int, default=2)
    ap.add_argument("--walkers", type=int, default=16, help="independent chains (imh) or emcee walkers")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--burn", type=int, default=8)
    ap.add_argument("--draws", type=int, default=100, help="posterior draws of the predictive band")
    ap.add_argument("--ss-periods", type=int, default=2, help="periods from rest for the periodic steady state")
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "oscillator_mcmc_coverage.jsonl"))
    args = ap.parse_args(argv)
    if not 0 <= args.burn < args.steps:
        ap.error(f"--burn must be in [0, --steps), got {args.burn}")
    out = Path(args.output)
    want = settings_of(args)
    seeds = args.seeds if args.seeds else range(args.first, args.first + args.records)
    if args.summarize is not None:
        return write_summaries(out, [Path(f) for f in args.summarize], want, list(seeds))
    done = {}
    if out.is_file():
        for line in out.read_text().splitlines():
            r = json.loads(line)
            if not r.get("summary") and r["settings"] == want:
                done[r["seed"]] = r
    test = hb.validation_multisine(TEST_SEED)
    for seed in seeds:
        if seed in done:
            continue
        row = one_record(seed, args, test)
        with open(out, "a") as fh:  # one complete line per record
            fh.write(json.dumps(row) + "\n")
        done[seed] = row
        c, p = row["chain"], row["predictive"]
        print(f"seed {seed}: {row['seconds']} s, covered90 "
              + " ".join(f"{k}={int(row['params'][k]['covered90'])}" for k in HYST)
              + f", tau max {max(c['tau'].values()):.1f}, ESS min {min(c['ess_bulk'].values()):.0f}"
              + f", R-hat max {max(c['rhat'].values()):.3f}, band coverage {p['coverage90_noisy']:.3f},"
              + f" rms {p['rms_mean_pred']:.2e} m" + ("" if c["converged"] else f"  FLAGGED {c['flags']}"),
              flush=True)
    rows = [done[s] for s in seeds if s in done]
    summary = summarize(rows)
    lines = [ln for ln in out.read_text().splitlines() if not json.loads(ln).get("summary")]
    write_text_atomic(out, "\n".join(lines + [json.dumps(summary)]) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
