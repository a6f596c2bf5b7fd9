"""Benchmark: the errors-in-variables likelihood against the conditional one on a swept sine.

Run ``python benchmarks/bench_eiv.py`` (``--help`` for options). Record: swept
sine 1--8 Hz over 20 s at 200 Hz (amplitude 1 at 1 Hz, -30 dB/decade),
Section 3.4 truth, Eq. 15 noise on x and z (default 2 %), seeds given. Prints
the machine and load, then per seed (one JSON line each to ``--out``):

* ``maximum``: the conditional maximum (Powell from the two-stage estimate)
  and the filter's maximum (Powell from the same estimate, q by maximum
  marginal likelihood there); relative errors, Laplace z-scores
  ``(max - truth) / sd`` and ``log L(max) - log L(truth)``;
* ``speed``: microseconds per log-likelihood evaluation per parameter set in
  batches of 32, both likelihoods alternated in the same run (ratios only are
  meaningful on a shared machine);
* ``posterior`` (``--posterior``): wall time of the conditional
  :func:`bayes_bw.sampler.sample` and of :func:`bayes_bw.eiv_posterior.sample_eiv` to the
  same stopping rule (R-hat <= 1.01, bulk ESS >= 1000), and whether each 90 %
  HDI covers the truth.
* ``pair`` (``--pair``, instead of the above): the package's posterior under
  both likelihoods, :func:`bayes_bw.sampler.sample` with
  ``likelihood="conditional"`` and ``likelihood="eiv"``, each from the same
  two-stage estimate (computed once per seed, not timed), default moves (the
  pilot and, where it is judged good, the independence move) and the default
  stopping rule (> 50 tau, R-hat <= 1.01, bulk ESS >= 1000). The order
  alternates between seeds (even seeds: conditional first) so that a drift
  of the machine's load does not favour one likelihood. Per run: wall and
  CPU time (``time.process_time`` of this process) of the whole call and the
  sampling wall time (pilot included), steps, tau, min bulk ESS, max R-hat,
  the pilot (independence move used, ``k_hat``, efficiency) and the load;
  then the EIV / conditional ratios of wall and CPU. With
  ``NUMBA_NUM_THREADS=1`` the CPU time is the single-thread cost, an upper
  bound on the wall time on two idle cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import optimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_posterior import machine  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic  # noqa: E402
from bayes_bw.eiv_posterior import sample_eiv  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood import LogPosterior  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood, laplace  # noqa: E402


def record(seed: int, noise: float, duration: float = 20.0):
    return synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, duration, 200.0), noise=noise, seed=seed)


def conditional_maximum(lp: LogPosterior, start: np.ndarray):
    f = lambda u: -lp.log_likelihood((start * (1 + u))[None])[0]  # noqa: E731
    r = optimize.minimize(f, np.zeros(start.size), method="Powell", options={"xtol": 1e-6, "ftol": 1e-10})
    return start * (1 + r.x), float(-r.fun)


def per_eval_us(fun, rows, repeats=5):
    fun(rows)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fun(rows)
        best = min(best, time.perf_counter() - t0)
    return best / rows.shape[0] * 1e6


def hdi_covers(draws: np.ndarray, truth: np.ndarray, prob=0.9) -> list[bool]:
    """Whether the shortest interval holding ``prob`` of the draws of each coordinate covers the truth."""
    flat = draws.reshape(-1, draws.shape[-1])
    out = []
    for j in range(flat.shape[1]):
        v = np.sort(flat[:, j])
        k = int(np.ceil(prob * v.size))
        i = int(np.argmin(v[k - 1:] - v[: v.size - k + 1]))
        out.append(bool(v[i] <= truth[j] <= v[i + k - 1]))
    return out


def run(seed, noise, posterior, rules, q_profile, duration, input_prior="resonator"):
    warnings.simplefilter("ignore")
    data = record(seed, noise, duration)
    truth = np.array(list(CANONICAL_TRUTH.values()) + [noise])
    est = estimate(data)
    cstart = np.r_[est.params.to_array(), est.sigma]
    lp = LogPosterior.from_data(data, excitation=est.excitation, eps_ref=est.sigma)
    cmax, cll = conditional_maximum(lp, cstart)
    csd = np.sqrt(np.diag(laplace(lp.log_likelihood, cmax)))
    t0 = time.perf_counter()
    lik = EIVLikelihood(data, start=est, prediction_rule=rules[0], update_rule=rules[1], q_profile=q_profile,
                        input_prior=input_prior)
    setup_s = time.perf_counter() - t0
    m = lik.maximize()
    ecov = laplace(lik.log_likelihood, m["point"])
    esd = np.sqrt(np.diag(ecov))
    out = {
        "seed": seed, "noise": noise, "duration": duration, "rules": rules, "q_profile": q_profile,
        "input_prior": input_prior, "q": lik.q,
        "eiv_setup_s": setup_s, "eiv_max_s": m["seconds"], "eiv_max_nfev": m["nfev"],
        "cond": {"max": cmax.tolist(), "rel_err": (cmax / truth - 1).tolist(), "z": ((cmax - truth) / csd).tolist(),
                 "dll_truth": cll - float(lp.log_likelihood(truth[None])[0])},
        "eiv": {"max": m["point"].tolist(), "rel_err": (m["point"] / truth - 1).tolist(),
                "z": ((m["point"] - truth) / esd).tolist(),
                "dll_truth": m["log_likelihood"] - float(lik.log_likelihood(truth[None])[0])},
    }
    rows = truth * (1 + 0.01 * np.random.default_rng(seed).standard_normal((32, truth.size)))
    us_c, us_e = [], []
    for _ in range(3):  # alternate, so that both see the same load
        us_c.append(per_eval_us(lp.log_likelihood, rows))
        us_e.append(per_eval_us(lik.log_likelihood, rows))
    out["speed"] = {"cond_us": min(us_c), "eiv_us": min(us_e), "ratio": min(us_e) / min(us_c),
                    "load": os.getloadavg()[0]}
    if posterior:
        from bayes_bw.sampler import sample

        t0 = time.perf_counter()
        res = sample(data, seed=seed, start=est, log_likelihood=False, progress=False)
        c_total = time.perf_counter() - t0
        summ = res.summary()
        t0 = time.perf_counter()
        run_e = sample_eiv(lik, start=m["point"], cov=ecov, seed=seed)
        e_total = time.perf_counter() - t0 + setup_s + m["seconds"]
        ed = run_e.draws
        mean = ed.reshape(-1, ed.shape[-1]).mean(axis=0)
        sd = ed.reshape(-1, ed.shape[-1]).std(axis=0)
        out["posterior"] = {
            "cond_wall_s": res.wall_s, "cond_total_s": c_total, "cond_steps": res.n_steps,
            "cond_ess_min": float(summ["ess_bulk"].min()), "cond_rhat_max": float(summ["r_hat"].max()),
            "cond_cover90": hdi_covers(res.draws, truth),
            "cond_z": ((summ["mean"].to_numpy() - truth) / summ["sd"].to_numpy()).tolist(),
            "eiv_wall_s": run_e.wall_s, "eiv_total_s": e_total, "eiv_steps": run_e.n_steps,
            "eiv_ess_min": run_e.ess_bulk, "eiv_rhat_max": run_e.r_hat, "eiv_converged": run_e.converged,
            "eiv_tau": float(np.max(run_e.tau)), "eiv_cover90": hdi_covers(ed, truth),
            "eiv_z": ((mean - truth) / sd).tolist(), "load": os.getloadavg()[0],
            "ratio_wall": run_e.wall_s / res.wall_s,
        }
    return out


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _pilot(res) -> dict | None:
    p = res.idata.posterior.attrs.get("pilot")
    if isinstance(p, str):
        p = json.loads(p)
    return p


def _timed_sample(data, est, seed, likelihood):
    from bayes_bw.sampler import sample

    l0, t0, c0 = os.getloadavg()[0], time.perf_counter(), time.process_time()
    res = sample(data, seed=seed, start=est, likelihood=likelihood, log_likelihood=False, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    summ = res.summary()
    pilot = _pilot(res)
    return res, {
        "likelihood": res.likelihood, "call_wall_s": wall, "call_cpu_s": cpu, "sampling_wall_s": res.wall_s,
        "steps": int(res.n_steps), "tau": float(np.max(res.tau)), "ess_bulk_min": float(summ["ess_bulk"].min()),
        "r_hat_max": float(summ["r_hat"].max()), "converged": bool(res.converged),
        "pilot_independence": None if pilot is None else pilot.get("independence"),
        "pilot_k_hat": None if pilot is None else pilot.get("k_hat"),
        "pilot_ess_fraction": None if pilot is None else pilot.get("ess_fraction"),
        "pilot_wall_s": None if pilot is None else pilot.get("wall_s"),
        "load_start": l0, "load_end": os.getloadavg()[0],
    }


def run_pair(seed, noise, duration):
    """Both posteriors of the package on one record, alternating order (module notes, ``pair``)."""
    warnings.simplefilter("ignore")
    data = record(seed, noise, duration)
    truth = np.array(list(CANONICAL_TRUTH.values()) + [noise])
    est = estimate(data)
    order = ("conditional", "eiv") if seed % 2 == 0 else ("eiv", "conditional")
    out = {"seed": seed, "noise": noise, "duration": duration, "order": list(order)}
    for lik in order:
        res, row = _timed_sample(data, est, seed, lik)
        summ = res.summary()
        row["cover90"] = hdi_covers(res.draws, truth)
        row["z"] = ((summ["mean"].to_numpy() - truth) / summ["sd"].to_numpy()).tolist()
        out[lik] = row
        print(f"# seed {seed} {lik:11s}: call {row['call_wall_s']:.1f} s wall, {row['call_cpu_s']:.1f} s CPU; "
              f"sampling {row['sampling_wall_s']:.1f} s wall; {row['steps']} steps, tau {row['tau']:.1f}, "
              f"ESS {row['ess_bulk_min']:.0f}, R-hat {row['r_hat_max']:.4f}, converged {row['converged']}; "
              f"pilot independence {row['pilot_independence']} (k_hat {row['pilot_k_hat']}); "
              f"load {row['load_start']:.1f}-{row['load_end']:.1f}", flush=True)
    e, c = out["eiv"], out["conditional"]
    out["ratios"] = {"call_wall": e["call_wall_s"] / c["call_wall_s"], "call_cpu": e["call_cpu_s"] / c["call_cpu_s"],
                     "sampling_wall": e["sampling_wall_s"] / c["sampling_wall_s"]}
    print(f"# seed {seed} EIV / conditional: call wall {out['ratios']['call_wall']:.2f}, "
          f"call CPU {out['ratios']['call_cpu']:.2f}, sampling wall {out['ratios']['sampling_wall']:.2f}", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0", help="comma-separated seeds")
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--posterior", action="store_true")
    ap.add_argument("--pair", action="store_true",
                    help="only the package's posterior under both likelihoods, default moves and rule (notes)")
    ap.add_argument("--rules", default="cubature,cubature", help="prediction,update rule")
    ap.add_argument("--q-profile", default="constant")
    ap.add_argument("--input-prior", default="resonator")
    ap.add_argument("--out", default=None, help="append JSON lines here")
    args = ap.parse_args(argv)
    print(machine(), flush=True)
    if args.pair:  # compile both likelihoods' kernels before any timed run (a 2 s record, short chains)
        warnings.simplefilter("ignore")
        from bayes_bw.sampler import sample

        t0, c0 = time.perf_counter(), time.process_time()
        small = record(99, args.noise, 2.0)
        for lik in ("conditional", "eiv"):
            sample(small, seed=0, likelihood=lik, max_steps=100, max_rhat=None, min_ess=None, progress=False)
        print(f"# warm-up (compilation): {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU",
              flush=True)
    for s in [int(v) for v in args.seeds.split(",")]:
        if args.pair:
            out = {"mode": "pair", "machine": machine(), "commit": _commit(), **run_pair(s, args.noise, args.duration)}
            line = json.dumps(out)
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as fh:
                    fh.write(line + "\n")
            continue
        out = run(s, args.noise, args.posterior, args.rules.split(","), args.q_profile, args.duration,
                  args.input_prior)
        line = json.dumps(out)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as fh:
                fh.write(line + "\n")


if __name__ == "__main__":
    main()
