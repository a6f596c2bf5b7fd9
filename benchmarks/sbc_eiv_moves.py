"""Does the sampler move the SBC ranks of ``benchmarks/sbc_eiv.py``? Its records under two sets of moves.

For each given draw of ``sbc_eiv.py`` (seed 2) the record stored in its run
directory is sampled again with the same prior box, start (the two-stage
estimate clipped into the box, ``start="clip"`` of the batch runner) and
likelihood (``"eiv"``), twice: ``moves="auto"`` (the default: a 200-step
pilot, then 80 % independence proposals from a Student t where PSIS judges
it good) and ``moves="ensemble"`` (the ensemble moves alone, the corrected
DE snooker), both to the package's default stopping rule (> 50 tau, R-hat
<= 1.01, bulk ESS >= 1000). Both chains target the same posterior; if the
pilot's mixture were biased, the posterior means would differ by more than
their Monte Carlo errors, in the direction of the SBC rank shifts. Printed
per draw and coordinate: ``(mean_auto - mean_ensemble) / sd`` and its Monte
Carlo sd ``sqrt(1/ESS_auto + 1/ESS_ensemble)``, the ratio of the posterior
sds, and ``(mean - truth) / sd`` under each; one JSON line per draw to ``--out``.

Usage: ``nice -n 10 python benchmarks/sbc_eiv_moves.py --draws 72,19,6,0,1,2``
(after ``sbc_eiv.py`` has sampled them; ``--runs`` its batch folder).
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
from sbc import BOX, NAMES

from bayes_bw import read_csv
from bayes_bw.batch.runner import _clipped_start
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.sampler import sample

HERE = Path(__file__).resolve().parent


def one(run_dir: Path, seed: int) -> dict:
    data = read_csv(run_dir / "data.csv")
    rec = json.loads((run_dir / "batch_record.json").read_text())
    truth = json.loads((run_dir / "data.json").read_text())["truth"]
    true = np.array([truth["params"][k] for k in NAMES[:6]] + [truth["eps"]])
    start, clipped = _clipped_start(data, "present", BOX, {})
    out = {"run": run_dir.name, "clipped": bool(clipped), "seed": seed, "batch_row_steps": rec["row"]["steps"]}
    for moves in ("auto", "ensemble"):
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            res = sample(data, start=start, priors=BOX, likelihood="eiv", moves=moves, seed=seed, max_steps=6000,
                         progress=False)
        s = res.summary()
        out[moves] = {"mean": s["mean"].tolist(), "sd": s["sd"].tolist(), "ess": s["ess_bulk"].tolist(),
                      "r_hat_max": float(s["r_hat"].max()), "steps": int(res.n_steps), "tau": float(np.max(res.tau)),
                      "converged": bool(res.converged), "wall_s": time.perf_counter() - t0,
                      "cpu_s": time.process_time() - c0, "load": os.getloadavg()[0]}
    a, e = out["auto"], out["ensemble"]
    ma, me, sa, se = (np.array(a["mean"]), np.array(e["mean"]), np.array(a["sd"]), np.array(e["sd"]))
    out["diff_in_sd"] = ((ma - me) / se).tolist()
    out["mc_sd_of_diff"] = np.sqrt(1 / np.array(a["ess"]) + 1 / np.array(e["ess"])).tolist()
    out["sd_ratio"] = (sa / se).tolist()
    out["z_auto"] = ((ma - true) / sa).tolist()
    out["z_ensemble"] = ((me - true) / se).tolist()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", default="72,19,6,0,1,2", help="comma-separated draw indices of sbc_eiv.py")
    p.add_argument("--runs", type=Path, default=HERE / "runs" / "sbc_eiv")
    p.add_argument("--seed", type=int, default=0, help="sampler seed of both runs")
    p.add_argument("--out", type=Path, default=HERE / "results" / "sbc_eiv_moves.jsonl")
    args = p.parse_args(argv)
    print(f"# load {os.getloadavg()}", flush=True)
    for i in [int(v) for v in args.draws.split(",")]:
        run_dir = args.runs / f"sbceiv_s2_L99_t2_{i:04d}"
        if not (run_dir / "data.csv").is_file():
            print(f"sbc_eiv_moves.py: no record in {run_dir}; run benchmarks/sbc_eiv.py first", file=sys.stderr)
            return 2
        out = {"i": i, **one(run_dir, args.seed)}
        with open(args.out, "a") as fh:
            fh.write(json.dumps(out) + "\n")
        print(f"draw {i}: auto {out['auto']['steps']} steps tau {out['auto']['tau']:.1f}, ensemble "
              f"{out['ensemble']['steps']} steps tau {out['ensemble']['tau']:.1f}")
        for j, k in enumerate(NAMES):
            print(f"  {k:6s} (auto - ens) / sd {out['diff_in_sd'][j]:+.3f} (MC sd {out['mc_sd_of_diff'][j]:.3f}), "
                  f"sd ratio {out['sd_ratio'][j]:.3f}, z auto {out['z_auto'][j]:+.2f}, "
                  f"z ens {out['z_ensemble'][j]:+.2f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
