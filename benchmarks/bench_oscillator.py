"""Speed and accuracy of the compiled oscillator simulator against solve_ivp.

Run: ``python benchmarks/bench_oscillator.py [--repeats 5] [-o results/bench_oscillator.json]``

One 8192-sample record of the Noël--Schoukens class (random-phase multisine,
20 lines 5--150 Hz, rms 50 N, fs = 750 Hz; the benchmark's true system,
``oscillator-bw``), input piecewise linear between the samples. Measured in
one run:

* the reference: ``solve_ivp`` DOP853, rtol 1e-10, one call per sample
  interval (the input's kinks fall on the boundaries);
* the baseline: one ``solve_ivp`` call over the record (RK45, default
  tolerances, ``max_step`` one sample interval), as a user would write it;
* ``simulate`` (one parameter set) and ``simulate_batch`` (P = 16), 20 RK4
  steps per sample (15 kHz, the benchmark's own rate), after compilation,
  best of ``--repeats``; microseconds per simulation, speed-up over the
  baseline and the max |y - y_ref| relative to max |y_ref|.

The machine is shared with other jobs: only the ratios within one run mean
anything.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numba
import numpy as np
import scipy
from _machine import cpu_model  # benchmarks/_machine.py
from scipy.integrate import solve_ivp

import bayes_bw
from bayes_bw._io import write_text_atomic
from bayes_bw.models import get_oscillator

TRUTH = dict(mass=2.0, damping=10.0, stiffness=5e4, alpha=5e4, beta=800.0, gamma=-1100.0, n=1.0)
FS = 750.0
N = 8192


def multisine(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    lines = np.linspace(5, 150, 20)
    u = sum(np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) for f in lines)
    return 50.0 * u / math.sqrt(len(lines) / 2)


def make_rhs(u, dt):
    p = TRUTH

    def rhs(s, x):
        k = min(int(s / dt), len(u) - 2)
        uk = u[k] + (u[k + 1] - u[k]) * (s - k * dt) / dt
        y, v, w = x
        zn = abs(w)
        wdot = p["alpha"] * v - p["beta"] * abs(v) * w - p["gamma"] * v * zn
        return [v, (uk - p["damping"] * v - p["stiffness"] * y - w) / p["mass"], wdot]

    return rhs


def best_time(func, repeats):
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "bench_oscillator.json"))
    args = ap.parse_args(argv)
    dt = 1 / FS
    u = multisine(N)
    t = dt * np.arange(N)
    osc = get_oscillator("oscillator-bw")
    p = osc.params(TRUTH)
    th = np.tile(p.to_array(), (16, 1))
    osc.simulate_batch(th, u, dt)  # compile or load from cache
    print("bayes_bw oscillator simulator benchmark: Noël--Schoukens system, 8192-sample multisine")
    print(f"  machine: {cpu_model()}; {os.cpu_count()} logical cores; numba threads {numba.get_num_threads()}; "
          f"load average {os.getloadavg()[0]:.2f} at start (shared machine: compare ratios only)")
    rhs = make_rhs(u, dt)

    t0 = time.perf_counter()
    x = np.zeros(3)
    y_ref = [0.0]
    for k in range(N - 1):
        sol = solve_ivp(rhs, (t[k], t[k + 1]), x, method="DOP853", rtol=1e-10, atol=[1e-14, 1e-12, 1e-9])
        x = sol.y[:, -1]
        y_ref.append(x[0])
    y_ref = np.array(y_ref)
    t_ref = time.perf_counter() - t0
    scale = float(np.max(np.abs(y_ref)))

    def baseline():
        return solve_ivp(rhs, (t[0], t[-1]), [0.0, 0.0, 0.0], t_eval=t, max_step=dt).y[0]

    y_base = baseline()
    t_base = best_time(baseline, max(1, args.repeats // 2))
    rows = [("solve_ivp DOP853 rtol 1e-10 (reference)", t_ref, 0.0),
            ("solve_ivp RK45 default tol (baseline)", t_base, float(np.max(np.abs(y_base - y_ref))) / scale)]
    y1 = osc.simulate(p, u, dt).y
    t1 = best_time(lambda: osc.simulate(p, u, dt), args.repeats)
    rows.append(("simulate, 1 set", t1, float(np.max(np.abs(y1 - y_ref))) / scale))
    yb = osc.simulate_batch(th, u, dt)
    tb = best_time(lambda: osc.simulate_batch(th, u, dt), args.repeats) / th.shape[0]
    rows.append((f"simulate_batch, P = {th.shape[0]}, per set", tb, float(np.max(np.abs(yb - y_ref[None]))) / scale))
    print(f"\n  {'method':<44}{'us/simulation':>15}{'speed-up':>10}{'rel. error':>12}")
    for name, sec, err in rows:
        print(f"  {name:<44}{sec * 1e6:>15.0f}{t_base / sec:>10.1f}{err:>12.2e}")
    out = {
        "benchmark": "bench_oscillator", "n_samples": N, "fs": FS, "steps_per_sample": 20,
        "machine": cpu_model(), "cores": os.cpu_count(), "numba_threads": numba.get_num_threads(),
        "load_average_start": os.getloadavg()[0], "shared_machine": True,
        "versions": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
                     "numba": numba.__version__, "bayes_bw": bayes_bw.__version__},
        "rows": [{"method": n, "us_per_simulation": s * 1e6, "speedup_vs_baseline": t_base / s,
                  "max_rel_error": e} for n, s, e in rows],
    }
    write_text_atomic(Path(args.output), json.dumps(out, indent=2) + "\n")
    print(f"\n  written {args.output}")


if __name__ == "__main__":
    main()
