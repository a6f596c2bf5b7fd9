"""The sampler's posterior against an importance sampler of the same density, on Table 6 records.

Why: the 50 % intervals of the Table 6 calibration test held the truth too
rarely (``tests/test_calibration_table6.py``). A simulation-based check
averages over many records; this one asks, record by record, whether the
kept draws of :func:`bayes_bw.sampler.sample` have the spread of the density
they sample.

For each record (the test's setting: Table 6 truth, ``harmonic(2.0, 3.0)``,
3 % Eq. 15 noise on x and z, noise seed ``s``, sampler seed ``s - 6100``) the
posterior is sampled with the default stopping rule (n_tau 50, ESS >= 1000,
R-hat <= 1.01). Its target, in the sampling coordinates u
(:class:`~bayes_bw.likelihood.SampledTarget`, the log-posterior plus the
log-Jacobian, the same floor), is then sampled independently by importance
sampling: ``M`` draws from a multivariate t (5 degrees of freedom) with the
chain's mean and 1.5^2 times its covariance in u, weights ``p(u) / q(u)``.
With an importance ESS in the thousands the weighted sd is exact to about
1 / sqrt(2 ESS), so a ratio sd(chain) / sd(importance) away from 1 by more
than a few times sqrt(1 / (2 ESS_chain) + 1 / (2 ESS_is)) (1.5-2 % here) is
the chain's error.

``--moves default`` uses the sampler's default moves (since de4afd9 the pilot's Student t with
independence proposals; before, :func:`bayes_bw._run.default_moves`), ``--moves ensemble`` the
latter alone (``moves="ensemble"``);
``--moves emcee`` emcee's own ``DEMove`` (80 %) and ``DESnookerMove`` (20 %)
classes (emcee 3.1.6's snooker, whose proposal and acceptance
:class:`bayes_bw._run.DESnookerMove` corrects). One JSON line per record is
appended to ``benchmarks/results/posterior_vs_importance.jsonl``.

Usage::

    nice -n 10 python benchmarks/posterior_vs_importance.py --seeds 6100 6101 6102 --moves emcee
    nice -n 10 python benchmarks/posterior_vs_importance.py --seeds 6100 6101 6102 --moves default
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from _machine import cpu_model  # benchmarks/_machine.py
from scipy import stats

from bayes_bw import harmonic, synthetic
from bayes_bw.likelihood import SampledTarget
from bayes_bw.sampler import _coordinates_of, sample

HERE = Path(__file__).resolve().parent
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
EPS = 0.03
NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
RUN = dict(n_walkers=32, max_steps=20000, check_every=100, n_tau=50.0, tau_rtol=0.05, max_rhat=1.01,
           min_ess=1000.0, progress=False, log_likelihood=False)


def moves(kind: str):
    if kind == "default":
        return None
    if kind == "ensemble":
        return "ensemble"
    import emcee

    return [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]


def weighted_quantile(x, w, p) -> float:
    o = np.argsort(x)
    return float(x[o][np.searchsorted(np.cumsum(w[o]), p)])


def one(seed: int, kind: str, m_draws: int) -> dict:
    data = synthetic("present", TABLE6, harmonic(2.0, 3.0), noise=EPS, seed=seed)
    c0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sample(data, seed=seed - 6100, moves=moves(kind), **RUN)
    lp = res.log_posterior
    target = SampledTarget(lp, _coordinates_of(lp, "scale-free"))
    th = res.flat_samples()
    u = target.to_sampling(th)
    q = stats.multivariate_t(loc=u.mean(axis=0), shape=np.cov(u.T) * 1.5**2, df=5,
                             seed=np.random.default_rng([seed, 7]))
    uu = q.rvs(m_draws)
    logp = np.concatenate([target(uu[j:j + 16]) for j in range(0, m_draws, 16)])
    logw = logp - q.logpdf(uu)
    logw -= logw[np.isfinite(logw)].max()
    w = np.where(np.isfinite(logw), np.exp(logw), 0.0)
    w /= w.sum()
    tt = target.from_sampling(uu)
    mean_is = w @ tt
    sd_is = np.sqrt(w @ (tt - mean_is) ** 2)
    true = np.array([TABLE6[k] for k in NAMES[:6]] + [EPS])
    summ = res.summary()
    out = {"seed": seed, "moves": kind, "n_steps": int(res.n_steps), "converged": bool(res.converged),
           "ess_chain_min": float(summ["ess_bulk"].min()), "ess_is": float(1 / np.sum(w**2)), "m_draws": m_draws,
           "cpu_s": time.process_time() - c0, "params": {}}
    for j, k in enumerate(NAMES):
        out["params"][k] = {
            "sd_ratio": float(th[:, j].std() / sd_is[j]),
            "mean_diff_sd": float((th[:, j].mean() - mean_is[j]) / sd_is[j]),
            "iqr_chain": [float(v) for v in np.quantile(th[:, j], [0.25, 0.75])],
            "iqr_is": [weighted_quantile(tt[:, j], w, 0.25), weighted_quantile(tt[:, j], w, 0.75)],
            "z_is": float((mean_is[j] - true[j]) / sd_is[j]),
        }
    return out


def commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=HERE,
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[6100, 6101, 6102])
    p.add_argument("--moves", choices=["default", "ensemble", "emcee"], default="default")
    p.add_argument("--draws", type=int, default=40000, help="importance draws per record (default 40000)")
    p.add_argument("--out", type=Path, default=HERE / "results" / "posterior_vs_importance.jsonl")
    args = p.parse_args(argv)
    head = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": platform.node(),
            "cpu": cpu_model(), "cores": os.cpu_count(), "commit": commit()}
    print(f"# {head['machine']} {head['cpu']}, load {os.getloadavg()}, commit {head['commit']}, moves {args.moves}")
    for s in args.seeds:
        rec = {**head, "load": os.getloadavg(), **one(s, args.moves, args.draws)}
        print(f"seed {s}: {rec['n_steps']} steps, chain ESS >= {rec['ess_chain_min']:.0f}, importance ESS "
              f"{rec['ess_is']:.0f}/{args.draws}, CPU {rec['cpu_s']:.1f} s; sd(chain)/sd(importance) "
              + " ".join(f"{k} {v['sd_ratio']:.3f}" for k, v in rec["params"].items()), flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
