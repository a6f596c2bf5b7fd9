"""Where the errors-in-variables likelihood's gamma bias comes from: the resonator prior's local frequency.

Run ``python benchmarks/eiv_gamma_bias.py --omega spline,true,cycles --seeds 0`` (``--help``).
Record: swept sine 1--8 Hz over 20 s at 200 Hz, Section 3.4 truth, Eq. 15
noise (default 2 %), ``synthetic(..., seed=s)`` -- the record of docs/eiv.md.
For each seed and each choice of the resonator's local frequency ``omega(t)``:

* ``phase``: the rate of the phase of the smoothing input model's analytic
  signal (:func:`bayes_bw.likelihood.eiv.phase_frequency`, the default of
  :class:`~bayes_bw.likelihood.eiv.EIVLikelihood`);
* ``spline``: the former default, ``sqrt(<xddot^2> / <xdot^2>)`` of the smoothing
  input model over a 0.5 s Hann window (:func:`bayes_bw.likelihood.eiv.local_frequency`);
* ``true_lf``: the same formula on the true input's derivatives;
* ``true``: the sweep's instantaneous angular frequency ``2 pi f(t)`` (oracle);
* ``cycles``: ``sqrt(<xdot^2> / var(x))`` of the smoothing input model over a
  boxcar window of ``--cycles`` local periods (iterated from the record-wide
  value), the window shifted inside the record at its ends;
  ``cycles_extrapolated``: the same, extrapolated linearly at the ends;
* ``crossings``: ``pi / (half period)`` between the zero crossings of the
  smoothing input model's x;
* ``ml_<init>``: ``log omega(t) = log omega_<init>(t) + hat functions`` (a node
  every 4 cycles; ``ml_cycles`` starts from ``cycles_extrapolated``) fitted
  jointly with ``q`` by maximum marginal likelihood at the two-stage estimate
  (:mod:`_omega_fit`);

q by maximum marginal likelihood at the two-stage estimate, the maximum by
Powell from it, Laplace z-scores ``(max - truth) / sd``, the gap
``log L(max) - log L(truth)``, the rms error of omega against ``2 pi f(t)``
over the first 2 s and over the record, and the mean square of the normalised
z-innovations at the truth over the first second. One JSON line per run to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _eiv_ref import TRUTH, record  # noqa: E402
from _omega_fit import fit_omega  # noqa: E402

from bayes_bw import swept_sine  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.likelihood.eiv import (  # noqa: E402
    EIVLikelihood,
    laplace,
    local_frequency,
    phase_frequency,
    transition,
)

F0, F1, DURATION, FS = 1.0, 8.0, 20.0, 200.0


def omega_cycles(x, xdot, dt, cycles=2.0, iterations=4, extrapolate=True):
    """``sqrt(<xdot^2> / var(x))`` over a centred boxcar window of ``cycles`` local periods, shape (N,).

    Where the centred window would leave the record, the window is shifted
    inside it (``extrapolate=False``) or the value is extrapolated linearly
    from a least-squares line through the first (last) whole-window values.
    """
    x = np.asarray(x, dtype=float)
    v = np.asarray(xdot, dtype=float)
    n = x.size
    cs = lambda a: np.concatenate([[0.0], np.cumsum(a)])  # noqa: E731
    c1, c2, cv = cs(x), cs(x * x), cs(v * v)
    w = np.full(n, np.sqrt(np.mean(v * v) / np.var(x)))
    idx = np.arange(n)
    for _ in range(iterations):
        half = np.maximum(1, np.round(0.5 * cycles * 2 * np.pi / w / dt)).astype(int)
        half = np.minimum(half, (n - 1) // 2)
        lo = np.clip(idx - half, 0, n - 1 - 2 * half)  # the window kept whole at the ends
        hi = lo + 2 * half + 1
        cnt = hi - lo
        mx = (c1[hi] - c1[lo]) / cnt
        vx = np.maximum((c2[hi] - c2[lo]) / cnt - mx * mx, 1e-300)
        w = np.sqrt((cv[hi] - cv[lo]) / cnt / vx)
        if extrapolate:
            inside = (idx - half >= 0) & (idx + half <= n - 1)
            if inside.sum() > 4:
                first, last = idx[inside][0], idx[inside][-1]
                for a, b, sl in ((first, min(first + 2 * half[first], last), slice(0, first)),
                                 (max(last - 2 * half[last], first), last, slice(last + 1, n))):
                    seg = np.arange(a, b + 1)
                    coef = np.polyfit(seg, w[seg], 1)
                    w[sl] = np.maximum(np.polyval(coef, idx[sl]), 0.1 * w[seg].min())
    return w


def _crossings(y, t):
    s = np.sign(y)
    i = np.where(s[:-1] * s[1:] < 0)[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def omega_crossings(x, t):
    """``pi / (half period)`` between successive zero crossings of ``x - mean(x)``, interpolated in t, shape (N,)."""
    ev = _crossings(np.asarray(x, dtype=float) - np.mean(x), np.asarray(t, dtype=float))
    return np.interp(t, 0.5 * (ev[1:] + ev[:-1]), np.pi / np.diff(ev))


def omega_of(kind, data, lik, cycles):
    t = np.asarray(data.t, dtype=float)
    if kind == "spline":
        return lik.omega
    if kind == "true":
        return 2 * np.pi * (F0 + (F1 - F0) * t / DURATION)
    if kind == "true_lf":
        exc = swept_sine(F0, F1, DURATION, FS)
        return local_frequency(exc.xdot, exc.xddot, lik.dt)
    if kind in ("cycles", "cycles_extrapolated"):
        exc = data.excitation()
        return omega_cycles(exc.x, exc.xdot, lik.dt, cycles, extrapolate=kind == "cycles_extrapolated")
    if kind == "phase":
        return phase_frequency(data.excitation().x, lik.dt)
    if kind == "crossings":
        return omega_crossings(data.excitation().x, t)
    raise ValueError(f"omega must be spline, true, true_lf, cycles or crossings, got {kind!r}")


def set_omega(lik, omega):
    """Replace the resonator's local frequency of ``lik`` (and refit q at its start)."""
    lik.omega = np.ascontiguousarray(omega, dtype=float)
    lik._F, lik._Q = transition(lik.omega, lik.dt, lik.q_scale)
    lik.q, lik.q_info = lik.fit_q(lik.start)


def run(seed, noise, kind, cycles):
    warnings.simplefilter("ignore")
    data = record(seed, noise)
    truth = np.r_[TRUTH, noise]
    est = estimate(data)
    t0 = time.perf_counter()
    lik = EIVLikelihood(data, start=est, frequency="window")  # then omega replaced, q refitted
    fit = None
    if kind.startswith("ml_"):  # ml_<init>: omega(t) and q by maximum marginal likelihood from <init>
        init = "cycles_extrapolated" if kind == "ml_cycles" else kind[3:]
        set_omega(lik, omega_of(init, data, lik, cycles))
        fit = fit_omega(lik, lik.omega)
    elif kind != "spline":
        set_omega(lik, omega_of(kind, data, lik, cycles))
    setup_s = time.perf_counter() - t0
    m = lik.maximize()
    sd = np.sqrt(np.abs(np.diag(laplace(lik.log_likelihood, m["point"]))))
    t = np.asarray(data.t)
    w_ref = 2 * np.pi * (F0 + (F1 - F0) * t / DURATION)
    rel = lik.omega / w_ref - 1
    ll_truth = float(lik.log_likelihood(truth[None])[0])
    inn = lik.innovations(truth)
    first = t < 1.0
    return {
        "seed": seed, "noise": noise, "omega": kind, "cycles": cycles if kind == "cycles" else None, "q": lik.q,
        "omega_rms_rel_err_0_2s": float(np.sqrt(np.mean(rel[t < 2] ** 2))),
        "omega_rms_rel_err": float(np.sqrt(np.mean(rel ** 2))),
        "max": m["point"].tolist(), "sd": sd.tolist(), "rel_err": (m["point"] / truth - 1).tolist(),
        "z": ((m["point"] - truth) / sd).tolist(), "ll_max": m["log_likelihood"], "ll_truth": ll_truth,
        "gap": m["log_likelihood"] - ll_truth,
        "zinn2_truth_first_s": float(np.mean(inn["z"][first] ** 2 / inn["var_z"][first])),
        "xinn2_truth_first_s": float(np.mean(inn["x"][first] ** 2 / inn["var_x"][first])),
        "seconds": time.perf_counter() - t0, "setup_s": setup_s, "omega_fit": fit,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--omega", default="spline,true,cycles", help="comma-separated choices")
    ap.add_argument("--cycles", type=float, default=2.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    for s in [int(v) for v in args.seeds.split(",")]:
        for kind in args.omega.split(","):
            line = json.dumps(run(s, args.noise, kind, args.cycles))
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as fh:
                    fh.write(line + "\n")


if __name__ == "__main__":
    main()
