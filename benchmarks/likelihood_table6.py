"""The conditional and the errors-in-variables posterior of the bundled ``swept_sine_table6``, in one process.

Run: ``python benchmarks/likelihood_table6.py`` (writes ``benchmarks/results/likelihood_table6.json``).

``sample(data, seed=0, likelihood=...)`` with ``"conditional"`` and with the
default ``"auto"`` (which takes the errors-in-variables filter on this
non-periodic record with noise on x); wall and CPU time of each whole call
(two-stage estimate, setup and sampling), the load average, the choice and
the summary. The README's "Which likelihood" paragraph quotes this file.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path

from bayes_bw import load_dataset
from bayes_bw.sampler import sample

OUT = Path(__file__).parent / "results" / "likelihood_table6.json"


def main():
    data = load_dataset("swept_sine_table6")
    out = {}
    for lik in ("conditional", "auto"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            c0 = time.process_time()
            post = sample(data, seed=0, likelihood=lik)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
        row = {"likelihood": lik, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "load": os.getloadavg()[0],
               "choice": post.idata.posterior.attrs.get("likelihood_choice"), "converged": bool(post.converged),
               "n_steps": int(post.n_steps), "summary": post.summary().to_dict()}
        out[lik] = row
        print(json.dumps({k: row[k] for k in ("likelihood", "wall_s", "cpu_s", "load", "n_steps")}), flush=True)
    OUT.write_text(json.dumps(out, default=str, indent=1) + "\n")


if __name__ == "__main__":
    main()
