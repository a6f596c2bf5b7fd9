"""Where the errors-in-variables posterior's low eps on the rail profile comes from.

Run ``nice -n 10 python benchmarks/eiv_rail_eps.py`` (``--help``). Records: those of
``benchmarks/coverage_eiv.py --excitation rail`` (the bundled ``rail_unevenness`` profile, Section
3.4 truth, Eq. 15 noise 2 % on x and z, noise seeds ``--seed0 + i``), each with the filter the
default chooses there (the window resonator, q by maximum marginal likelihood at the two-stage
estimate). For each record, at the true model parameters:

* ``eps_peak``: the maximum over eps of the log-likelihood with the six model parameters at the
  truth (a parabola through 7 points on 0.95--1.05 times the truth), of the whole
  prediction-error decomposition and of its x-terms and z-terms separately
  (``EIVLikelihood.innovations``: the one-step-ahead terms of x~ and of z~ given x~ at the same
  sample), in units of the true eps;
* ``state_ratio``: the mean over the samples of ``(mu - s)^2 / P`` of the filtered state
  ``(x, xdot, xddot, z_BW)`` against the true state ``s`` (1 for a filter whose claimed variances
  are right; the filtered means and covariances of ``benchmarks/_eiv_ref.ckf_states``);
* ``z_state``: the z-innovation's predicted variance minus its noise part (the claimed state
  part) against the mean of ``innovation^2 - eps^2 z_true^2`` (the realised state part), over the
  samples where the noise is above the floor.

``--forcing auto`` uses the default's forcing (the low-pass forcing on this profile; its filtered
states are not exposed, so ``state_ratio`` is None there). ``--q-scan`` adds, for the first record,
the same at q times 0.1, 0.3, 3, 10 (the filter's q is
the maximum-marginal-likelihood one); ``--floors`` the eps peak with the floors set from eps = 0.02
instead of the two-stage estimate's eps. One JSON line per record (and setting) to ``--out``;
``--summary`` prints the means. Each line also has ``newton_z``: the one-step Newton estimate's z from
the truth (``benchmarks/eiv_sweep_law.py``'s ``newton_z``; a mean over the records away from 0 by more
than about 2 / sqrt(R) is a bias of the maximum in its own sd).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _eiv_ref import ckf_states  # noqa: E402
from _machine import cpu_model  # noqa: E402
from eiv_sweep_law import newton_z  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, get_model, synthetic  # noqa: E402
from bayes_bw.estimate import estimate  # noqa: E402
from bayes_bw.excitation import rail_unevenness  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood  # noqa: E402
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "eiv_rail_eps.jsonl"
NAMES = ("c", "m", "alpha", "beta", "gamma", "n")
TRUTH = np.array([CANONICAL_TRUTH[k] for k in NAMES])
EPS = 0.02
GRID = np.linspace(0.95, 1.05, 7)


def _peak(values) -> float:
    c = np.polyfit(GRID, values, 2)
    return float(-c[1] / (2 * c[0]))


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def measure(lik: EIVLikelihood, true_state, z_true, q=None) -> dict:
    parts = {"x": [], "z": [], "total": []}
    for g in GRID:
        row = np.r_[TRUTH, EPS * g]
        if q is None:
            inn = lik.innovations(row)
        else:
            inn = _innovations_at_q(lik, row, q)
        lx = -0.5 * (np.log(2 * np.pi * inn["var_x"]) + inn["x"] ** 2 / inn["var_x"])
        lz = -0.5 * (np.log(2 * np.pi * inn["var_z"]) + inn["z"] ** 2 / inn["var_z"])
        parts["x"].append(lx[1:].sum())
        parts["z"].append(lz[1:].sum())
        parts["total"].append(lx[1:].sum() + lz[1:].sum())
    if lik._F.shape[1] == 3:
        total, _, mu, P = ckf_states(lik, np.r_[TRUTH, EPS][None], q=q)
        err2 = (mu[0] - true_state)[1:] ** 2 / np.diagonal(P[0], axis1=1, axis2=2)[1:]
        ratio = dict(zip(("x", "xdot", "xddot", "z_bw"), np.mean(err2, axis=0).round(4).tolist()))
    else:  # the filtered states of the low-pass-forced filter are not exposed
        total, ratio = lik.log_likelihood(np.r_[TRUTH, EPS][None], q=q), None
    inn = lik.innovations(np.r_[TRUTH, EPS]) if q is None else _innovations_at_q(lik, np.r_[TRUTH, EPS], q)
    noise = EPS**2 * z_true**2
    above = noise > lik.sigma0**2
    claimed = inn["var_z"] - np.maximum(noise, lik.sigma0**2)
    realised = inn["z"] ** 2 - noise
    nz = newton_z(lik)[0] if q is None else np.full(7, np.nan)
    return {
        "newton_z": dict(zip(("c", "m", "alpha", "beta", "gamma", "n", "eps"), np.round(nz, 4).tolist())),
        "q": float(lik.q if q is None else q),
        "log_likelihood_truth": float(total[0]),
        "eps_peak": {k: _peak(v) for k, v in parts.items()},
        "state_ratio": ratio,
        "z_state": {"claimed": float(claimed[above].mean()), "realised": float(realised[above].mean()),
                    "noise": float(noise[above].mean()), "fraction_above_floor": float(above.mean())},
        "innovation_ms": {"x": float(np.mean(inn["x"] ** 2 / inn["var_x"])),
                          "z": float(np.mean(inn["z"] ** 2 / inn["var_z"]))},
    }


def _innovations_at_q(lik, row, q):
    saved = lik.q
    try:
        lik.q = q
        return lik.innovations(row)
    finally:
        lik.q = saved


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=16)
    ap.add_argument("--seed0", type=int, default=13000)
    ap.add_argument("--q-scan", action="store_true")
    ap.add_argument("--floors", action="store_true")
    ap.add_argument("--forcing", choices=("white", "auto"), default="white",
                    help="the filter's forcing: white (the four-state filter) or the default's choice (low-pass "
                         "on this profile); recorded in each line's 'setting'")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--summary", action="store_true")
    args = ap.parse_args(argv)
    if args.summary:
        summary(args.out)
        return
    exc = rail_unevenness(duration=20, fs=200, band=(0.5, 10), rms=0.5, slope_db_per_decade=-30, seed=11)
    sim = get_model("present").simulate(CANONICAL_TRUTH, exc)
    true_state = np.c_[exc.x, exc.xdot, exc.xddot, sim.z_bw]
    head = {"machine": cpu_model(), "commit": os.popen("git rev-parse --short HEAD").read().strip()}
    for i in range(args.reps):
        seed = args.seed0 + i
        t0 = time.process_time()
        d = synthetic("present", CANONICAL_TRUTH, exc, noise=EPS, seed=seed)
        est = estimate(d)
        lik = EIVLikelihood(d, start=est, forcing=args.forcing)
        settings = [("default" if args.forcing == "white" else f"forcing {lik.forcing}", lik, None)]
        if args.q_scan and i == 0:
            settings += [(f"q x{f:g}", lik, f * lik.q) for f in (0.1, 0.3, 3.0, 10.0)]
        if args.floors:
            lik_f = EIVLikelihood(d, start=est, input_prior=lik.input_prior, frequency=lik.frequency,
                                  sigma0_x=SIGMA0_NOISE_REL * EPS * _rms(d.x),
                sigma0=SIGMA0_NOISE_REL * EPS * _rms(d.z))
            settings.append(("floors at eps = 0.02", lik_f, None))
        for name, lk, q in settings:
            prior = f"{lk.input_prior} {lk.frequency} {lk.forcing} {lk.corner}"
            out = {"seed": seed, "setting": name, "prior": prior,
                   "eps_ref": lk.eps_ref, **measure(lk, true_state, sim.z, q), **head,
                   "load": os.getloadavg()[0]}
            with open(args.out, "a") as fh:
                fh.write(json.dumps(out) + "\n")
            print(seed, name, json.dumps({k: out[k] for k in ("q", "eps_peak", "state_ratio", "z_state")}),
                  flush=True)
        print(f"   {time.process_time() - t0:.1f} s CPU", flush=True)


def summary(path: Path) -> None:
    rows = [json.loads(line) for line in open(path)]
    for name in dict.fromkeys(r["setting"] for r in rows):
        sel = [r for r in rows if r["setting"] == name]
        pk = {k: np.array([r["eps_peak"][k] for r in sel]) for k in ("x", "z", "total")}
        sr = {k: np.mean([r["state_ratio"][k] for r in sel]) if sel[0]["state_ratio"] else float("nan")
              for k in ("x", "xdot", "xddot", "z_bw")}
        zc = np.mean([r["z_state"]["claimed"] / r["z_state"]["realised"] for r in sel])
        se = {k: v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else float("nan") for k, v in pk.items()}
        print(f"{name} ({len(sel)} records): eps peak / truth " + ", ".join(
            f"{k} {v.mean():.4f} (median {np.median(v):.4f}, se {se[k]:.4f})" for k, v in pk.items())
              + "; state (mu - s)^2 / P " + ", ".join(f"{k} {v:.3f}" for k, v in sr.items())
              + f"; z state variance claimed / realised {zc:.3f}")
        nz = [r.get("newton_z") for r in sel if r.get("newton_z")]
        if nz:
            zz = np.array([[v[k] for k in v] for v in nz])
            print("   one-step Newton z from the truth, mean (rms) over " + f"{len(nz)} records: " + ", ".join(
                f"{k} {m:+.2f} ({r:.2f})" for k, m, r in zip(nz[0], np.nanmean(zz, axis=0),
                                                           np.sqrt(np.nanmean(zz**2, axis=0))))
                  + f"; records with a non-finite z (Hessian not negative definite): {int(np.isnan(zz).any(1).sum())}")


if __name__ == "__main__":
    main()
