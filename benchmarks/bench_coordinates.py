"""Sampling coordinates compared in one run: steps, tau and wall time to the stopping rule.

The cases are those of ``bench_geometry.py`` (canonical, Table 5 at 3 Hz,
Table 6 at 3 Hz with 3 % noise). Each is sampled from the same two-stage
estimate with the same seed under several *variants* of the sampler, run one
after the other in this process so that wall times are comparable as ratios
(the machine is shared):

``old``
    the sampler as it was: walkers in the paper's parameters
    (``coordinates="paper"``), the default box in any units
    (``prior_scale=None``), ``constraints="bouc-wen-stable"``;
``log``
    log c and log eps only;
``scale-free``
    the default (:mod:`bayes_bw.likelihood.coordinates`);
``scale-free+log_n``
    the default with log n as well;
``scale-free+ensemble``
    the default coordinates with the ensemble moves alone (``moves="ensemble"``:
    the sampler before the pilot and its independence move, which ``scale-free``
    runs by default since commit de4afd9).

The stopping rule is the sampler's default (> 50 tau, tau settled to 5 %,
R-hat <= 1.01, bulk ESS >= 1000), capped at ``--max-steps``. One JSON line per
case and variant is appended to ``--out``.

Usage::

    python benchmarks/bench_coordinates.py --variants old scale-free
    python benchmarks/bench_coordinates.py --cases table6_3hz --variants log scale-free scale-free+log_n
    python benchmarks/bench_coordinates.py --variants scale-free+ensemble scale-free --seed 0 1 2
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
from bench_geometry import CASES, _git_commit, geometry, make_data  # benchmarks/bench_geometry.py

from bayes_bw.estimate import estimate
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.likelihood import Coordinates, LogPosterior, Transform, default_coordinates
from bayes_bw.sampler import sample

VARIANTS = ("old", "log", "scale-free", "scale-free+log_n", "scale-free+ensemble")
RESULTS = Path(__file__).resolve().parent / "results" / "coordinates.jsonl"


def _with_log_n(lp: LogPosterior) -> Coordinates:
    """The scale-free coordinates with n sampled in log (beta, gamma then keyed on log n's untransformed n)."""
    base = default_coordinates(lp.prior, lp.data_scale)
    # n is the partner of beta and gamma and must stay untransformed there: use log n only when they are
    # scaled without it (slope 0), i.e. a scale-free set whose beta/gamma scale at the record's mean n
    trs = []
    for t in base.transforms:
        if t.param in ("beta", "gamma"):
            trs.append(Transform(t.param, t.name, "linear", const=t.const))
        elif t.param == "n":
            trs.append(Transform("n", "log_n", "log"))
        else:
            trs.append(t)
    return Coordinates(base.params, trs, name="scale-free+log_n")


def options(variant: str, data) -> dict:
    if variant == "old":
        return dict(coordinates="paper", prior_scale=None, constraints="bouc-wen-stable")
    if variant in ("log", "scale-free"):
        return dict(coordinates=variant)
    if variant == "scale-free+log_n":
        return dict(coordinates=_with_log_n(LogPosterior.from_data(data)))
    if variant == "scale-free+ensemble":
        return dict(coordinates="scale-free", moves="ensemble")
    raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")


def _json(v):
    """An attribute as stored (arviz keeps lists and dicts as JSON text)."""
    return json.loads(v) if isinstance(v, str) else v


def _names(v) -> list:
    # (lines written before 2026-12-15T12:30Z hold the JSON text split into characters)
    v = _json(v)
    return list(v) if v is not None else []


def run(case: str, variant: str, seed: int, max_steps: int) -> dict:
    data = make_data(case)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = estimate(data)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, start=est, seed=seed, max_steps=max_steps, progress=False, log_likelihood=False,
                     **options(variant, data))
    t_call = time.perf_counter() - t0
    summ = res.summary()
    return {
        "case": case, "variant": variant, "seed": seed, "max_steps": max_steps, "n_steps": int(res.n_steps),
        "converged": bool(res.converged), "sampling_names": _names(res.idata.posterior.attrs.get("sampling_names")),
        "pilot": _json(res.idata.posterior.attrs.get("pilot")), "moves": _json(res.idata.posterior.attrs.get("moves")),
        "tau": {k: float(v) for k, v in zip(res.names, res.tau)}, "tau_max": float(np.max(res.tau)),
        "ess_bulk_min": float(summ["ess_bulk"].min()), "r_hat_max": float(summ["r_hat"].max()),
        "posterior_mean": {k: float(v) for k, v in zip(res.names, summ["mean"])},
        "posterior_sd": {k: float(v) for k, v in zip(res.names, summ["sd"])},
        "geometry": geometry(res), "wall_sample_s": float(res.wall_s), "wall_call_s": t_call,
        "load": os.getloadavg(), "message": res.message,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--variants", nargs="+", default=["old", "scale-free"], choices=VARIANTS)
    ap.add_argument("--seed", type=int, nargs="+", default=[0])
    ap.add_argument("--max-steps", type=int, default=20000)
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--no-save", action="store_true")
    args = ap.parse_args(argv)
    common = {"commit": _git_commit(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "cpus": os.cpu_count()}
    print(f"{'case':<12}{'variant':<22}{'seed':>5}{'steps':>7}{'conv':>6}{'tau max':>9}{'ESS min':>9}{'R-hat':>8}"
          f"{'wall s':>8}", flush=True)
    for case in args.cases:
        for variant, seed in [(v, s) for s in args.seed for v in args.variants]:
            rec = {**common, **run(case, variant, seed, args.max_steps)}
            print(f"{case:<12}{variant:<22}{seed:>5}{rec['n_steps']:>7}{'yes' if rec['converged'] else 'no':>6}"
                  f"{rec['tau_max']:>9.1f}{rec['ess_bulk_min']:>9.0f}{rec['r_hat_max']:>8.3f}"
                  f"{rec['wall_sample_s']:>8.1f}", flush=True)
            if not args.no_save:
                args.out.parent.mkdir(parents=True, exist_ok=True)
                with open(args.out, "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
