"""The errors-in-variables filter's input prior on broadband (rail-profile) records, and on the Table 6 sweep.

Run ``python benchmarks/eiv_rail.py --record rail --seeds 0,1,2,3,4,5 --variants cond,phase,window,wiener``
(``--help``). Records:

* ``rail``: the generator settings of the bundled ``rail_unevenness`` record
  (its sidecar: Section 3.4 truth, :func:`bayes_bw.rail_unevenness` with
  duration 20 s, 200 Hz, band 0.5--10 Hz, rms 0.5, -30 dB/decade, profile
  seed 11), Eq. 15 noise ``--noise`` on x and z, ``synthetic(..., seed=s)``;
* ``table6``: the bundled ``swept_sine_table6`` settings (Table 6 truth, linear
  sweep 1--10 Hz over 20 s, amplitude 3 at 1 Hz, -30 dB/decade), same noise.

Variants: ``cond`` (the conditional likelihood), ``phase``, ``window`` (the
resonator with :func:`~bayes_bw.likelihood.eiv.phase_frequency` /
:func:`~bayes_bw.likelihood.eiv.local_frequency`), ``wiener`` (the integrated
Wiener prior), ``auto`` (the constructor's default choice). ``--floor-eps``: the
filter's variance floors from that noise level instead of the two-stage estimate's. Protocol of
docs/eiv.md: maximum by Powell from the two-stage estimate, q by maximum
marginal likelihood there, Laplace z-scores ``(max - truth) / sd``, the gap
``log L(max) - log L(truth)`` (chi^2_7 / 2: mean 3.5, 99 % 9.2), the mean
square of the normalised x and z innovations at the truth and at the maximum.
One JSON line per (seed, variant) to ``--out``, with the load average.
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

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bayes_bw import rail_unevenness, swept_sine, synthetic  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood import LogPosterior  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood, laplace  # noqa: E402
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL, default_sigma0  # noqa: E402

SIDECARS = Path(__file__).resolve().parent.parent / "bayes_bw" / "datasets"
NAMES = {"rail": "rail_unevenness", "table6": "swept_sine_table6"}


def record(kind: str, seed: int, noise: float):
    """The record of ``kind`` made with its sidecar's generator settings and truth, noise seed ``seed``.

    Returns ``(dataset, truth (7,))``.
    """
    meta = json.loads((SIDECARS / f"{NAMES[kind]}.json").read_text())
    prov, tr = meta["provenance"], meta["truth"]
    exc_args = {k: v for k, v in prov["excitation"].items() if k != "kind"}
    if kind == "rail":
        exc_args["band"] = tuple(exc_args["band"])
        exc = rail_unevenness(**exc_args)
    else:
        exc = swept_sine(**exc_args)
    params = dict(tr["params"])
    data = synthetic(tr["model"], params, exc, noise=noise, seed=seed, noise_on="both")
    return data, np.r_[list(params.values()), noise]


def _ms(inn):
    return float(np.mean(inn["x"] ** 2 / inn["var_x"])), float(np.mean(inn["z"] ** 2 / inn["var_z"]))


def conditional(data, est, truth):
    t0 = time.perf_counter()
    start = np.r_[est.params.to_array(), est.sigma]
    lp = LogPosterior.from_data(data, excitation=est.excitation, eps_ref=est.sigma)
    f = lambda u: -lp.log_likelihood((start * (1 + u))[None])[0]  # noqa: E731
    r = optimize.minimize(f, np.zeros(start.size), method="Powell", options={"xtol": 1e-6, "ftol": 1e-10})
    mx, ll = start * (1 + r.x), float(-r.fun)
    sd = np.sqrt(np.abs(np.diag(laplace(lp.log_likelihood, mx))))
    return {"max": mx.tolist(), "sd": sd.tolist(), "rel_err": (mx / truth - 1).tolist(),
            "z": ((mx - truth) / sd).tolist(), "ll_max": ll, "gap": ll - float(lp.log_likelihood(truth[None])[0]),
            "seconds": time.perf_counter() - t0}


def filter_run(data, est, truth, variant, floor_eps=None):
    t0 = time.perf_counter()
    kw = {"phase": dict(frequency="phase"), "window": dict(frequency="window"),
          "wiener": dict(input_prior="wiener"), "auto": {}}[variant]
    if floor_eps is not None:  # both floors from this noise level instead of the two-stage estimate's
        kw["sigma0"] = default_sigma0(data.z, floor_eps)
        kw["sigma0_x"] = SIGMA0_NOISE_REL * floor_eps * float(np.sqrt(np.mean(np.square(data.x))))
    lik = EIVLikelihood(data, start=est, **kw)
    setup = time.perf_counter() - t0
    m = lik.maximize()
    cov = laplace(lik.log_likelihood, m["point"])
    sd = np.sqrt(np.abs(np.diag(cov)))
    neg = bool(np.any(np.linalg.eigvalsh((cov + cov.T) / 2) <= 0))
    ll_truth = float(lik.log_likelihood(truth[None])[0])
    d = lik.describe()
    return {"q": lik.q, "ll_start": lik.q_info.get("log_likelihood"), "input_prior": lik.input_prior,
            "frequency": lik.frequency, "choice": d.get("prior_choice"), "floor_eps": floor_eps,
            "eps_ref": lik.eps_ref, "sigma0": lik.sigma0, "sigma0_x": lik.sigma0_x,
            "max": m["point"].tolist(), "sd": sd.tolist(), "rel_err": (m["point"] / truth - 1).tolist(),
            "z": ((m["point"] - truth) / sd).tolist(), "hessian_not_nd": neg, "ll_max": m["log_likelihood"],
            "ll_truth": ll_truth, "gap": m["log_likelihood"] - ll_truth,
            "innov2_truth_xz": _ms(lik.innovations(truth)), "innov2_max_xz": _ms(lik.innovations(m["point"])),
            "setup_s": setup, "max_s": m["seconds"], "nfev": m["nfev"], "seconds": time.perf_counter() - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--record", choices=sorted(NAMES), default="rail")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--variants", default="cond,phase,window,wiener")
    ap.add_argument("--tag", default="")
    ap.add_argument("--floor-eps", type=float, default=None,
                    help="set the filter's variance floors from this eps instead of the two-stage estimate's")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    for s in [int(v) for v in args.seeds.split(",")]:
        data, truth = record(args.record, s, args.noise)
        est = estimate(data)
        for v in args.variants.split(","):
            load0 = os.getloadavg()[0]
            res = conditional(data, est, truth) if v == "cond" else filter_run(data, est, truth, v, args.floor_eps)
            line = json.dumps({"record": args.record, "seed": s, "noise": args.noise, "variant": v,
                               "tag": args.tag, "truth": truth.tolist(),
                               "load": [load0, os.getloadavg()[0]], **res})
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as fh:
                    fh.write(line + "\n")


if __name__ == "__main__":
    main()
