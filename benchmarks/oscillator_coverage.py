"""Coverage of the oscillator fit's 90 % intervals on Noël--Schoukens records.

Run: ``python benchmarks/oscillator_coverage.py [--records 20] [--periods 5] [-o results/oscillator_coverage.jsonl]``

For each seed s = 0 .. records-1: an estimation record (multisine phases from
s, noise sd 8e-6 m from s + 1, ``periods`` periods of 8192 samples) is fitted
with :func:`bayes_bw.oscillator_fit.fit_oscillator`; the Gaussian (Wald)
90 % interval ``estimate +- 1.645 se`` of each of alpha, beta, gamma, n is
checked against the truth. One JSON line per record (resumable: seeds already
in the output are skipped), then a summary line on stdout. The intervals are
the Laplace approximation of the posterior under flat priors; they are not
MCMC intervals.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bayes_bw import hysteretic_benchmark as hb
from bayes_bw.oscillator_fit import fit_oscillator

NAMES = ("alpha", "beta", "gamma", "n")
Z90 = 1.6448536269514722


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--periods", type=int, default=5)
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "oscillator_coverage.jsonl"))
    args = ap.parse_args(argv)
    out = Path(args.output)
    done = {}
    if out.is_file():
        for line in out.read_text().splitlines():
            r = json.loads(line)
            if r["periods"] == args.periods:
                done[r["seed"]] = r
    for seed in range(args.records):
        if seed in done:
            continue
        t0 = time.perf_counter()
        fit = fit_oscillator(hb.estimation_record(seed, periods=args.periods))
        row = {"seed": seed, "periods": args.periods, "success": fit.success, "nfev": fit.nfev,
               "seconds": round(time.perf_counter() - t0, 1), "params": fit.params, "stderr": fit.stderr,
               "rel_error": {k: fit.params[k] / hb.TRUTH[k] - 1 for k in NAMES},
               "covered90": {k: abs(fit.params[k] - hb.TRUTH[k]) <= Z90 * fit.stderr[k] for k in NAMES}}
        with open(out, "a") as fh:  # one complete line per record
            fh.write(json.dumps(row) + "\n")
        done[seed] = row
        print(f"seed {seed}: {row['seconds']} s, rel. errors "
              + ", ".join(f"{k} {row['rel_error'][k]:+.2%}" for k in NAMES), flush=True)
    rows = [done[s] for s in range(args.records)]
    cover = {k: sum(r["covered90"][k] for r in rows) / len(rows) for k in NAMES}
    worst = {k: max(abs(r["rel_error"][k]) for r in rows) for k in NAMES}
    print(json.dumps({"records": len(rows), "coverage90": cover, "max_abs_rel_error": worst}))


if __name__ == "__main__":
    main()
