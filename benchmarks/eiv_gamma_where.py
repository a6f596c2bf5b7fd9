"""Where in the record the filter's gamma information comes from, and how the prior fits there.

Run ``python benchmarks/eiv_gamma_where.py --maxima benchmarks/results/eiv_gamma_bias.jsonl``.
Seed 0 of the docs/eiv.md record. For the resonator frequency ``spline`` (the
0.5 s window, ``frequency="window"``) and ``phase`` (the default): the gamma
slice through the filter's maximum (others held there) split into the x and
z terms of the prediction-error decomposition; the log-likelihood difference
between gamma at the maximum and gamma = 0.2 by time band; the mean square of
the normalised x- and z-innovations at the truth by time band; and the
resonator frequency's error against the sweep's ``2 pi f(t)`` by time band.
One JSON line per frequency to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _eiv_ref import TRUTH, record  # noqa: E402
from eiv_gamma_bias import omega_of, set_omega  # noqa: E402

from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood  # noqa: E402

BANDS = ((0, 1), (1, 2), (2, 5), (5, 10), (10, 20))


def terms(lik, rows):
    _, ll = lik._run(rows, pointwise=True)
    llx = -0.5 * (np.log(2 * np.pi) + np.log(ll[:, :, 2]) + ll[:, :, 1] ** 2 / ll[:, :, 2])
    llz = -0.5 * (np.log(2 * np.pi) + np.log(ll[:, :, 4]) + ll[:, :, 3] ** 2 / ll[:, :, 4])
    return llx, llz, ll


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maxima", required=True)
    ap.add_argument("--omega", default="spline,phase")
    ap.add_argument("--gammas", default="0.2,0.25,0.3,0.35,0.4")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    rows = [json.loads(v) for v in open(args.maxima) if v.strip()]
    data = record(0)
    est = estimate(data)
    t = np.asarray(data.t)
    truth = np.r_[TRUTH, 0.02]
    for kind in args.omega.split(","):
        mx = np.array([r for r in rows if r["seed"] == 0 and r["omega"] == kind and r["noise"] == 0.02][-1]["max"])
        lik = EIVLikelihood(data, start=est, frequency="window")
        if kind != "spline":
            set_omega(lik, omega_of(kind, data, lik, 2.0))
        gam = [float(g) for g in args.gammas.split(",")]
        pts = np.repeat(mx[None], len(gam) + 2, 0)
        pts[: len(gam), 4] = gam
        pts[len(gam), 4] = 0.2  # gamma = truth, others at the maximum
        pts[-1] = truth
        llx, llz, ll = terms(lik, pts)
        top = int(np.argmax(llx.sum(1)[: len(gam)] + llz.sum(1)[: len(gam)]))
        g_at = len(gam)  # row with gamma = 0.2
        w_ref = 2 * np.pi * (1 + 7 * t / 20)
        rel = lik.omega / w_ref - 1
        # the maximum's own gamma against gamma = 0.2 (others at the maximum)
        lx_m, lz_m, _ = terms(lik, mx[None])
        out = {
            "seed": 0, "omega": kind, "q": lik.q, "max": mx.tolist(),
            "slice_gamma": gam,
            "slice_dll": ((llx + llz).sum(1)[: len(gam)] - (lx_m + lz_m).sum()).tolist(),
            "slice_dll_x": (llx.sum(1)[: len(gam)] - lx_m.sum()).tolist(),
            "slice_dll_z": (llz.sum(1)[: len(gam)] - lz_m.sum()).tolist(),
            "slice_best_gamma_on_grid": gam[top],
            "bands_s": BANDS,
            "dll_max_vs_gamma_0.2_x": [float((lx_m[0] - llx[g_at])[(t >= a) & (t < b)].sum()) for a, b in BANDS],
            "dll_max_vs_gamma_0.2_z": [float((lz_m[0] - llz[g_at])[(t >= a) & (t < b)].sum()) for a, b in BANDS],
            "zinn2_truth": [float(np.mean((ll[-1, :, 3] ** 2 / ll[-1, :, 4])[(t >= a) & (t < b)])) for a, b in BANDS],
            "xinn2_truth": [float(np.mean((ll[-1, :, 1] ** 2 / ll[-1, :, 2])[(t >= a) & (t < b)])) for a, b in BANDS],
            "omega_rms_rel_err": [float(np.sqrt(np.mean(rel[(t >= a) & (t < b)] ** 2))) for a, b in BANDS],
            "omega_at_t": {str(s): [float(lik.omega[int(s * 200)]), float(w_ref[int(s * 200)])]
                           for s in (0.0, 0.1, 0.2, 0.25, 0.3, 0.5, 1.0, 2.0, 10.0)},
        }
        line = json.dumps(out)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as fh:
                fh.write(line + "\n")


if __name__ == "__main__":
    main()
