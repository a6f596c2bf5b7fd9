"""Joint posterior (one theta over several records): does it converge, in which sampling coordinates?

Two sets of bundled records, sampled with :func:`bayes_bw.joint.sample_joint`
(seed 0, the default stopping rule with ``min_ess=400``, at most
``--max-steps`` steps):

``canonical``
    ``harmonic_{3,5,7}hz_5pct``: one parameter set (Section 3.4) at three
    frequencies -- a joint model that holds;
``table5``
    ``table5_{3,5,7}hz``: the paper's Table 5 sets, a different theta at each
    frequency -- a shared theta is a misfit.

One JSON line per set, coordinates, variant and seed is appended to
``--out``, with the walkers' median m over the kept steps (a spread across
walkers shows separate modes) and each walker's median log-posterior over the
kept steps relative to the best walker's (``walker_level``; a walker tens of
units below sits in another, lower mode).

Variants (``--variants``, measured in the same run):

``before``
    no pre-burn (``reseed_gap=None``): the chain starts from the start ball;
``after``
    the default pre-burn, which re-seeds walkers stranded more than
    ``RESEED_GAP`` log-posterior units below the best walker.

``--moves``: ``auto`` (the default since commit de4afd9: after the pre-burn, a
200-step pilot and, where its Student t fits, 80 % independence proposals) and/or
``ensemble`` (the DE and snooker moves alone, the sampler before it); each line
records which, and the pilot's verdict.

Usage::

    python benchmarks/bench_joint.py --records canonical --coordinates scale-free paper
    python benchmarks/bench_joint.py --records table5 --variants before after --seeds 0 1 2
    python benchmarks/bench_joint.py --moves ensemble auto --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import bayes_bw
from bayes_bw import load_dataset
from bayes_bw.joint import sample_joint

try:
    from bayes_bw.joint import RESEED_GAP
except ImportError:  # a tree before the pre-burn: only "before" is meaningful
    RESEED_GAP = None

RECORDS = {"canonical": [f"harmonic_{f}hz_5pct" for f in (3, 5, 7)], "table5": [f"table5_{f}hz" for f in (3, 5, 7)]}
VARIANTS = {"before": None, "after": RESEED_GAP}
RESULTS = Path(__file__).resolve().parent / "results" / "joint.jsonl"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", nargs="+", default=list(RECORDS), choices=list(RECORDS))
    ap.add_argument("--coordinates", nargs="+", default=["scale-free"], choices=["scale-free", "log", "paper"])
    ap.add_argument("--max-steps", type=int, default=6000)
    ap.add_argument("--variants", nargs="+", default=["after"], choices=list(VARIANTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--moves", nargs="+", default=["auto"], choices=["auto", "ensemble"])
    ap.add_argument("--tag", default="", help="stored with each line (e.g. the commit of the package measured)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    for which in args.records:
        recs = [load_dataset(n) for n in RECORDS[which]]
        for coords, variant, seed, moves in [(c, v, s, m) for c in args.coordinates for v in args.variants
                                             for s in args.seeds for m in args.moves]:
            t0 = time.perf_counter()
            has_gap = "reseed_gap" in inspect.signature(sample_joint).parameters
            opts = {"reseed_gap": VARIANTS[variant]} if has_gap else {}
            if moves != "auto":
                opts["moves"] = moves
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = sample_joint(recs, seed=seed, max_steps=args.max_steps, min_ess=400, coordinates=coords,
                                 log_likelihood=False, **opts)
            s = r.summary()
            level = np.median(np.asarray(r.idata.sample_stats["lp"]), axis=1)  # per walker, kept draws
            rec = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "records": RECORDS[which],
                   "coordinates": coords, "variant": variant, "seed": seed, "moves": moves,
                   "pilot": r.idata.posterior.attrs.get("pilot"), "load": os.getloadavg(),
                   "tag": args.tag, "package": str(Path(bayes_bw.__file__).parent),
                   "pre_burn": r.pre_burn.to_dict() if getattr(r, "pre_burn", None) is not None else None,
                   "n_steps": int(r.n_steps), "converged": bool(r.converged),
                   "tau": dict(zip(r.names, map(float, r.tau))), "rhat_max": float(s["r_hat"].max()),
                   "ess_min": float(s["ess_bulk"].min()), "wall_s": time.perf_counter() - t0,
                   "mean": dict(zip(r.names, map(float, s["mean"]))), "sd": dict(zip(r.names, map(float, s["sd"]))),
                   "walker_median_m": [float(v) for v in np.median(r.chain[r.burn:, :, 1], axis=0)],
                   "walker_level": [float(v) for v in level - level.max()],
                   "log_posterior_best_median": float(level.max()),
                   "message": r.message}
            print(json.dumps(rec), flush=True)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            with open(args.out, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
