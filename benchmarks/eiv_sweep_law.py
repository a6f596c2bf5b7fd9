"""The beta and n bias of the AM-FM spline's modulation law on fast sweeps, and the parametric sweep law.

Run ``nice -n 10 python benchmarks/eiv_sweep_law.py`` (``--help``). Records: the swept sines of
``benchmarks/coverage_eiv.py`` and ``tests/test_calibration_eiv.py`` (``swept_sine(1, 8, D)``, Section
3.4 truth, Eq. 15 noise 2 % on x and z), D = 4 s (noise seeds 12000+, the CI test's), 8 s and 20 s
(11000+). For each record and input prior (the generalised resonator ``d(xddot)/dt = a2 xddot + a1
xdot + w`` of a modulation law, q by maximum marginal likelihood at the two-stage estimate):

* ``exact``: the law of the generator (``f = 1 + 7 t / D``, amplitude ``f^-1.5``);
* ``spline K``: :func:`bayes_bw.likelihood.eiv.amfm_fit` of the measured x with a knot every K cycles
  (K = 3 is the package's ``AMFM_CYCLES``); ``clean spline K`` the same fit of the noise-free x
  (is the spline's error its representation or the noise?);
* ``sweep``: :func:`bayes_bw.likelihood.eiv.sweep_fit` of the measured x (``frequency="sweep"``).

It stores the one-step Newton estimate's z from the truth, ``z = (C g) / sqrt(diag C)`` with ``g`` and
``-C^-1`` the finite-difference gradient and Hessian of the log-likelihood at the truth (relative
steps 1e-3, one batched call of 113 rows): for a likelihood whose maximum is unbiased, z is about
standard normal per coordinate; a mean z over the records away from 0 by more than about
2 / sqrt(R) is a bias of the maximum in its own sd. Also q and log L at the truth. One JSON line
per record and prior to ``--out``; ``--summary`` prints the mean and rms z per prior and duration.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_model  # noqa: E402

import bayes_bw.likelihood.eiv as eiv  # noqa: E402
from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood._amfm import amfm_fit  # noqa: E402
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "eiv_sweep_law.jsonl"
NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
TRUTH = np.r_[[CANONICAL_TRUTH[k] for k in NAMES[:6]], 0.02]
SEED0 = {4.0: 12000, 8.0: 11000, 20.0: 11000}


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def exact_law(duration: float, t: np.ndarray) -> dict:
    k = 7.0 / duration
    f = 1.0 + k * t
    p = -1.5
    return {"x0": 0.0, "rms": 0.0, "rate": p * k / f, "drate": -p * k**2 / f**2, "ddrate": 2 * p * k**3 / f**3,
            "omega": 2 * math.pi * f, "domega": np.full_like(t, 2 * math.pi * k), "ddomega": np.zeros_like(t)}


def newton_z(lik) -> np.ndarray:
    d = TRUTH.size
    h = 1e-3 * TRUTH
    rows = [TRUTH]
    for i in range(d):
        for s in (1, -1):
            r = TRUTH.copy()
            r[i] += s * h[i]
            rows.append(r)
    pairs = [(i, j) for i in range(d) for j in range(i + 1, d)]
    for i, j in pairs:
        for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            r = TRUTH.copy()
            r[i] += si * h[i]
            r[j] += sj * h[j]
            rows.append(r)
    ll = lik.log_likelihood(np.array(rows))
    g, H = np.zeros(d), np.zeros((d, d))
    for i in range(d):
        fp, fm = ll[1 + 2 * i], ll[2 + 2 * i]
        g[i] = (fp - fm) / (2 * h[i])
        H[i, i] = (fp - 2 * ll[0] + fm) / h[i] ** 2
    for m, (i, j) in enumerate(pairs):
        pp, pm, mp, mm = ll[1 + 2 * d + 4 * m : 5 + 2 * d + 4 * m]
        H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4 * h[i] * h[j])
    C = np.linalg.inv(-H)
    with np.errstate(invalid="ignore"):
        return (C @ g) / np.sqrt(np.diag(C)), float(ll[0])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="4,8,20")
    ap.add_argument("--reps", type=int, default=16, help="records per duration (8 on the 20 s sweep)")
    ap.add_argument("--priors", default="exact,spline 3,spline 2,spline 1.5,sweep",
                    help="comma-separated: exact, spline K, clean spline K, sweep")
    ap.add_argument("--floors-at", type=float, default=None,
                    help="set the filter's variance floors from this eps instead of the two-stage estimate's "
                    "(SIGMA0_NOISE_REL eps rms(.)); stored as the prior's name suffix")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--summary", action="store_true")
    args = ap.parse_args(argv)
    if args.summary:
        summary(args.out)
        return
    head = {"machine": cpu_model(), "commit": os.popen("git rev-parse --short HEAD").read().strip()}
    real_fit = eiv.amfm_fit
    for dur in (float(v) for v in args.durations.split(",")):
        exc = swept_sine(1.0, 8.0, dur, 200.0)
        reps = args.reps if dur < 20 else max(1, args.reps // 2)
        for i in range(reps):
            seed = SEED0[dur] + i
            data = synthetic("present", CANONICAL_TRUTH, exc, noise=0.02, seed=seed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                est = estimate(data)
            for prior in args.priors.split(","):
                t0 = time.process_time()
                freq = "sweep" if prior == "sweep" else "amfm"
                try:
                    if prior == "exact":
                        law = exact_law(dur, np.asarray(exc.t))
                        eiv.amfm_fit = lambda x, dt, law=law, **kw: law
                    elif prior.startswith("spline"):
                        cyc = float(prior.split()[1])
                        eiv.amfm_fit = lambda x, dt, cyc=cyc, **kw: amfm_fit(x, dt, cycles=cyc)
                    elif prior.startswith("clean spline"):
                        clean = amfm_fit(np.asarray(exc.x), float(exc.t[1] - exc.t[0]), cycles=float(prior.split()[2]))
                        eiv.amfm_fit = lambda x, dt, clean=clean, **kw: clean
                    floors = {}
                    if args.floors_at is not None:
                        floors = {"sigma0_x": SIGMA0_NOISE_REL * args.floors_at * _rms(data.x),
                                  "sigma0": SIGMA0_NOISE_REL * args.floors_at * _rms(data.z)}
                    lik = eiv.EIVLikelihood(data, start=est, input_prior="resonator", frequency=freq, **floors)
                    z, ll = newton_z(lik)
                finally:
                    eiv.amfm_fit = real_fit
                name = prior if args.floors_at is None else f"{prior}, floors at eps {args.floors_at:g}"
                out = {"duration": dur, "seed": seed, "prior": name, "eps_ref": lik.eps_ref, "q": lik.q,
                       "log_likelihood_truth": ll,
                       "z": dict(zip(NAMES, [None if not np.isfinite(v) else float(v) for v in z])),
                       "cpu_s": time.process_time() - t0, **head, "load": os.getloadavg()[0]}
                with open(args.out, "a") as fh:
                    fh.write(json.dumps(out) + "\n")
            print(f"{dur:g} s record {seed} done", flush=True)


def summary(path: Path) -> None:
    rows = [json.loads(line) for line in open(path)]
    for dur in sorted({r["duration"] for r in rows}):
        for prior in dict.fromkeys(r["prior"] for r in rows if r["duration"] == dur):
            sel = [r for r in rows if r["duration"] == dur and r["prior"] == prior]
            z = np.array([[np.nan if r["z"][k] is None else r["z"][k] for k in NAMES] for r in sel])
            ll = np.mean([r["log_likelihood_truth"] for r in sel])
            print(f"{dur:g} s, {prior} ({len(sel)} records; q median {np.median([r['q'] for r in sel]):.3g}, "
                  f"mean log L(truth) {ll:.1f}): mean z " + " ".join(f"{v:+.2f}" for v in np.nanmean(z, 0))
                  + " | rms z " + " ".join(f"{v:.2f}" for v in np.sqrt(np.nanmean(z**2, 0))))


if __name__ == "__main__":
    main()
