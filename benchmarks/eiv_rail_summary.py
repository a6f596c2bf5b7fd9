"""Tables of ``benchmarks/results/eiv_rail.jsonl`` (from ``benchmarks/eiv_rail.py``) for docs/eiv.md.

Run ``python benchmarks/eiv_rail_summary.py [FILE]``. Per record, noise and variant: one row per seed
(q, marginal log L at the start, log L at the truth, z, gap, innovations' mean square at the truth,
seconds, load), then the rms of z over the seeds and the mean gap; the bundled records' runs
(``--tag bundled``) apart. The conditional likelihood's eps
enters as |eps| (its likelihood depends on eps^2).
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

DEFAULT = Path(__file__).resolve().parent / "results" / "eiv_rail.jsonl"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    rows = [json.loads(line) for line in open(argv[0] if argv else DEFAULT)]
    groups = defaultdict(dict)
    for d in rows:  # the last run of each (record, noise, variant, floor, seed) counts
        key = (d["record"], d["noise"], d["variant"], d.get("floor_eps"), d.get("tag") == "bundled")
        groups[key][d["seed"]] = d
    for key in sorted(groups, key=lambda k: (k[0], k[1], k[4], k[3] or 0, k[2])):
        print(f"\n{key[0]}, noise {key[1]}, {key[2]}" + (f", floors from eps {key[3]}" if key[3] else "")
              + (", the bundled record" if key[4] else ""))
        zs, gaps = [], []
        for s, d in sorted(groups[key].items()):
            mx = np.array(d["max"])
            truth = np.array(d["truth"])
            mx[-1] = abs(mx[-1])
            z = (mx - truth) / np.array(d["sd"])
            zs.append(z)
            gaps.append(d["gap"])
            inn = d.get("innov2_truth_xz")
            ch = (d.get("choice") or {}).get("frequency")
            print(f"| {s} | {d.get('q', 0):.3g} | {d.get('ll_start') or 0:.0f} | {d.get('ll_truth') or 0:.0f} | "
                  + ", ".join(f"{v:.1f}" for v in z) + f" | {d['gap']:.1f} | "
                  + (f"{inn[0]:.2f}, {inn[1]:.2f}" if inn else "–")
                  + f" | {d['seconds']:.0f} | {d['load'][0]:.0f} | {ch or ''} | "
                  + ", ".join(f"{100 * v:+.1f}" for v in mx / truth - 1) + " |")
        zs = np.array(zs)
        print("rms z:", ", ".join(f"{v:.2f}" for v in np.sqrt(np.mean(zs**2, axis=0))),
              f"| mean gap {np.mean(gaps):.2f}")


if __name__ == "__main__":
    main()
