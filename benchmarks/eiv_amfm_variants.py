"""Which part of the fitted AM-FM law moves beta and n: the amplitude rate, the frequency, the basis?

Records of ``benchmarks/coverage_eiv.py`` (8 s, 1--8 Hz sweep, 2 %, noise
seed 11000 + i). The filter from the two-stage estimate with the AM-FM
resonator built from (``--set parts``) the fit of :func:`~bayes_bw.likelihood.eiv.amfm_fit`
(``fit3``: the default, quartic, a knot every 3 cycles; ``fit2``, ``fit4``: other
spacings), the fit without its second derivatives (``fit3_nodd``), the fit with the
exact amplitude rate (``fit3_exactrate``) or the exact frequency
(``fit3_exactomega``) of the sweep's law; or (``--set basis``) the exact law
(``exact``), the default fit (``f34``), quintic splines (``f35``) and quintic
splines with a knot every 2 cycles (``f25``). Each: q by maximum marginal
likelihood at the start (``lls`` the marginal likelihood there, ``llt`` at the
truth), Powell's maximum and Laplace z (c, m, alpha, beta, gamma, n, eps).
One JSON line per record and variant to stdout and to
``benchmarks/results/eiv_amfm_variants.jsonl``.

Usage: ``python benchmarks/eiv_amfm_variants.py --set parts 0 1 2``
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic
from bayes_bw.estimate import estimate
from bayes_bw.likelihood.eiv import EIVLikelihood, amfm_coefficients, amfm_fit, general_transition, laplace

OUT = Path(__file__).resolve().parent / "results" / "eiv_amfm_variants.jsonl"


def variants(which, x, exact, n):
    if which == "basis":
        return {"exact": exact, "f34": amfm_fit(x, 0.005), "f35": amfm_fit(x, 0.005, degree=5),
                "f25": amfm_fit(x, 0.005, cycles=2, degree=5)}
    out = {}
    for cyc in (3.0, 2.0, 4.0):
        fit = amfm_fit(x, 0.005, cycles=cyc)
        out[f"fit{cyc:g}"] = fit
        if cyc == 3.0:
            out["fit3_nodd"] = dict(fit, ddrate=np.zeros(n), ddomega=np.zeros(n))
            out["fit3_exactrate"] = dict(fit, rate=exact["rate"], drate=exact["drate"], ddrate=exact["ddrate"])
            out["fit3_exactomega"] = dict(fit, omega=exact["omega"], domega=exact["domega"],
                                          ddomega=exact["ddomega"])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="+", type=int)
    ap.add_argument("--set", choices=("parts", "basis"), default="parts")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    truth = np.array(list(CANONICAL_TRUTH.values()) + [0.02])
    for i in args.records:
        data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 8.0, 200.0), noise=0.02, seed=11000 + i)
        est = estimate(data)
        t = np.asarray(data.t)
        k = 7 / 8
        f = 1 + k * t
        exact = {"rate": -1.5 * k / f, "omega": 2 * np.pi * f, "drate": 1.5 * k**2 / f**2,
                 "domega": np.full(t.size, 2 * np.pi * k), "ddrate": -3 * k**3 / f**3, "ddomega": np.zeros(t.size)}
        lik = EIVLikelihood(data, start=est, frequency="phase")
        for name, lam in variants(args.set, data.x, exact, t.size).items():
            lik._F, lik._Q = general_transition(*amfm_coefficients(lam), 0.005)
            lik.q, info = lik.fit_q(lik.start)
            llt = float(lik.log_likelihood(truth[None])[0])
            m = lik.maximize()
            sd = np.sqrt(np.abs(np.diag(laplace(lik.log_likelihood, m["point"]))))
            row = {"i": i, "set": args.set, "v": name, "q": round(lik.q, 3), "lls": round(info["log_likelihood"], 1),
                   "llt": round(llt, 1), "z": np.round((m["point"] - truth) / sd, 2).tolist()}
            print(json.dumps(row), flush=True)
            with open(OUT, "a") as fh:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
