"""Model comparison and joint fit on the bundled non-periodic records, conditional and errors-in-variables.

Tasks (``--tasks``; each appends one JSON line to ``--out`` and is skipped when
its key is already there, so an interrupted run resumes):

``cmp-cond:<record>``
    :func:`bayes_bw.compare.compare_models` of ``bw, coupled, present`` with
    ``likelihood="conditional"`` (PSIS-LOO), as the README quoted it before;
``cmp-eiv:<record>``
    the same with ``likelihood="auto"`` (errors-in-variables on these records:
    ``bw, present`` by approximate leave-future-out, the coupled model left out);
``joint:<name>``
    :func:`bayes_bw.joint.sample_joint` of the records of ``JOINTS[name]``,
    ``likelihood="auto"`` (each record's own choice) and ``"conditional"``.

Records: ``swept_sine_table6`` and ``rail_unevenness``. Seed 0 everywhere;
chains at most ``--max-steps`` (4000) with the default stopping rule and
``min_ess=--min-ess`` (400), LFO from the first quarter with refits of
``--refit-steps`` (500) steps. CPU seconds are ``time.process_time`` of the
process (all numba threads). Tasks can run as separate processes, one output
file each (``benchmarks/results/compare_eiv/<task>.jsonl``).

Usage::

    nice -n 10 python benchmarks/compare_eiv.py --tasks cmp-eiv:swept_sine_table6 \
        --out benchmarks/results/compare_eiv/cmp-eiv_swept_sine_table6.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _machine import cpu_model  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, load_dataset  # noqa: E402
from bayes_bw.compare import compare_models  # noqa: E402
from bayes_bw.exceptions import ConvergenceWarning  # noqa: E402
from bayes_bw.joint import sample_joint  # noqa: E402

RECORDS = ("swept_sine_table6", "rail_unevenness")
#: Joint fits: rail_unevenness (non-periodic, errors-in-variables under auto) with the periodic 3 Hz record of
#: the same (Section 3.4) truth at 2 % (conditional under auto).
JOINTS = {"rail+harmonic3": ("rail_unevenness", "harmonic_3hz_2pct")}
DEFAULT_TASKS = ([f"cmp-cond:{r}" for r in RECORDS] + [f"cmp-eiv:{r}" for r in RECORDS]
                 + [f"joint:{j}" for j in JOINTS])


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _compare(record: str, likelihood: str, max_steps: int, min_ess: float, refit_steps: int) -> dict:
    data = load_dataset(record)
    t0 = time.perf_counter()

    def progress(i, fit):
        print(f"  {record} {likelihood}: {fit.model} done after {time.perf_counter() - t0:.0f} s "
              f"({fit.posterior.n_steps} steps)", flush=True)

    res = compare_models(data, models=("bw", "coupled", "present"), likelihood=likelihood, seed=0,
                         sample_kwargs={"max_steps": max_steps, "min_ess": min_ess},
                         lfo_options={"refit_steps": refit_steps}, on_model=progress)
    d = res.to_dict()
    d["table"] = json.loads(res.table().to_json(orient="index"))
    d["text"] = res.format()
    d["truth"] = data.truth
    for name, f in res.fits.items():
        s = f.posterior.summary()
        d["models"][name]["summary"] = {k: {"mean": float(s.loc[k, "mean"]), "sd": float(s.loc[k, "sd"]),
                                            "r_hat": float(s.loc[k, "r_hat"])} for k in s.index}
        d["models"][name]["message"] = f.posterior.message
    return d


def _joint(name: str, likelihood: str, max_steps: int, min_ess: float) -> dict:
    recs = [load_dataset(r) for r in JOINTS[name]]
    res = sample_joint(recs, "present", seed=0, max_steps=max_steps, min_ess=min_ess, likelihood=likelihood)
    s = res.summary()
    truth = dict(CANONICAL_TRUTH)
    z = {k: (float(s.loc[k, "mean"]) - truth[k]) / float(s.loc[k, "sd"]) for k in truth}
    return {"records": list(JOINTS[name]), "likelihood_lines": res.likelihood_lines(), "message": res.message,
            "converged": bool(res.converged), "n_steps": int(res.n_steps), "wall_s": float(res.wall_s),
            "E_z": {k: float(v) for k, v in res.E_z().items()},
            "summary": {k: {"mean": float(s.loc[k, "mean"]), "sd": float(s.loc[k, "sd"]),
                            "r_hat": float(s.loc[k, "r_hat"]), "ess_bulk": float(s.loc[k, "ess_bulk"])}
                        for k in s.index},
            "z_truth": z}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/results/compare_eiv.jsonl")
    ap.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    ap.add_argument("--max-steps", type=int, default=4000)
    ap.add_argument("--min-ess", type=float, default=400.0)
    ap.add_argument("--refit-steps", type=int, default=500)
    args = ap.parse_args(argv)
    out = Path(args.out)
    done = set()
    if out.is_file():
        done = {json.loads(line)["key"] for line in out.read_text().splitlines() if line.strip()}
    for task in args.tasks:
        kind, _, what = task.partition(":")
        keys = [f"{task}:auto", f"{task}:conditional"] if kind == "joint" else [task]
        for key in keys:
            if key in done:
                print(f"{key}: done", flush=True)
                continue
            cpu0, wall0, load0 = time.process_time(), time.perf_counter(), os.getloadavg()[0]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                if kind in ("cmp-cond", "cmp-eiv"):
                    res = _compare(what, "conditional" if kind == "cmp-cond" else "auto", args.max_steps,
                                   args.min_ess, args.refit_steps)
                elif kind == "joint":
                    res = _joint(what, key.rsplit(":", 1)[1], args.max_steps, args.min_ess)
                else:
                    raise SystemExit(f"unknown task {task!r}")
            row = {"key": key, "cpu_s": time.process_time() - cpu0, "wall_s_total": time.perf_counter() - wall0,
                   "load": [load0, os.getloadavg()[0]], "machine": cpu_model(), "commit": _commit(),
                   "max_steps": args.max_steps, "min_ess": args.min_ess, "refit_steps": args.refit_steps,
                   "result": res}
            with out.open("a") as fh:
                fh.write(json.dumps(row, default=float) + "\n")
            print(f"{key}: {row['cpu_s']:.0f} cpu-s, {row['wall_s_total']:.0f} s", flush=True)
            if "text" in res:
                print(res["text"], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
