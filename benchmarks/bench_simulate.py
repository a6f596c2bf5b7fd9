"""Speed and accuracy of the compiled simulator against a plain solve_ivp loop.

Run: ``python benchmarks/bench_simulate.py [--repeats 7]``

Everything is measured in one run on the canonical Section 3.4 case
(``GeneralizedBoucWen``, truth c=0.05, m=0.6, alpha=1, beta=0.8, gamma=0.2, n=3;
x = sin(2 pi 3 t), 200 Hz, 10 cycles, 667 samples):

* the reference: ``solve_ivp`` LSODA, rtol 1e-10, atol 1e-12, max_step half a
  sample interval, Python right-hand side with the analytic velocity;
* ``simulate_batch`` with P = 32 and P = 256 parameter sets, after
  compilation, best of ``--repeats`` calls, microseconds per simulation;
* the baseline: a Python loop of ``solve_ivp`` (RK45, default tolerances) with
  the same right-hand side, best of ``--repeats`` loops;
* the max |z - z_ref| of each;
* for information, simulate_batch on the coarsest grid (substeps = 1) and on
  one thread;
* the substep rule, before and after in the same run: ``simulate_batch`` on the
  grid of the phase rule alone (``substeps=exc.default_substeps()``, the
  default before the amplitude entered the rule) and with the default
  (:meth:`~bayes_bw.models.HysteresisModel.substeps_for`), for the canonical
  case, the Table 6 set at x0 = 2, 5 Hz and the Section 3.4 truth at x0 = 2,
  7 Hz, with max |z - z_ref| of each; and a batch whose rows need two grids.

The goal of the simulator: at least 150x faster per simulation than the
baseline, at an error at least 1000x smaller.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numba
import numpy as np
import scipy
from _machine import cpu_model  # benchmarks/_machine.py
from scipy.integrate import solve_ivp

import bayes_bw
from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic

#: Table 6 of the paper (c, m, alpha, beta, gamma, n).
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
SPEED_GOAL = 150.0
ERROR_GOAL = 1000.0


def make_rhs(theta, omega, x0):
    """Eq. 6b with the analytic velocity x0 w cos(w t); returns (rhs, damping)."""
    c, m, alpha, beta, gamma, n = theta

    def velocity(t):
        return x0 * omega * math.cos(omega * t)

    def rhs(t, y):
        v = velocity(t)
        z = y[0]
        zn = abs(z) ** n
        return [alpha * v - beta * abs(v) * math.copysign(zn, z) - gamma * v * zn]

    def damping(t):
        v = velocity(t)
        return 0.0 if v == 0.0 else math.copysign(c * abs(v) ** m, v)

    return rhs, damping


def solve(rhs, damping, t, **kw):
    sol = solve_ivp(rhs, (t[0], t[-1]), [0.0], t_eval=t, **kw)
    return sol.y[0] + np.array([damping(tt) for tt in t])


def best_time(func, repeats):
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="timing repeats (best is reported)")
    ap.add_argument("--ivp-loop", type=int, default=20, help="solve_ivp calls per timed loop")
    args = ap.parse_args(argv)

    model = GeneralizedBoucWen()
    exc = harmonic(1.0, 3.0)
    theta = model.params(CANONICAL_TRUTH).to_array()
    rhs, damping = make_rhs(theta, 2 * math.pi * 3.0, 1.0)
    t = exc.t

    model.simulate_batch(np.tile(theta, (16, 1)), exc)  # compile (or load from cache); starts the thread pool
    print("bayes_bw simulator benchmark: canonical Section 3.4 case")
    print(f"  machine: {cpu_model()}; {os.cpu_count()} logical cores; numba threads {numba.get_num_threads()} "
          f"(layer {numba.threading_layer()}); load average {os.getloadavg()[0]:.2f} at start")
    print(f"  versions: python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"numba {numba.__version__}, bayes_bw {bayes_bw.__version__}")
    g = exc.integration_grid()
    print(f"  input: {exc.n_samples} samples at {exc.fs:g} Hz, {g.n_reversals} reversals, {g.substeps} RK4 "
          f"substeps per sample ({g.h.size} steps)")

    t0 = time.perf_counter()
    z_ref = solve(rhs, damping, t, method="LSODA", rtol=1e-10, atol=1e-12, max_step=exc.dt / 2)
    t_ref = time.perf_counter() - t0
    print(f"  reference: solve_ivp LSODA rtol 1e-10, atol 1e-12, max_step dt/2: {t_ref * 1e3:.1f} ms")

    # baseline: plain solve_ivp loop (RK45, default tolerances)
    z_ivp = solve(rhs, damping, t, method="RK45")
    err_ivp = float(np.max(np.abs(z_ivp - z_ref)))
    loop = args.ivp_loop
    t_loop = best_time(lambda: [solve(rhs, damping, t, method="RK45") for _ in range(loop)], args.repeats)
    us_ivp = t_loop / loop * 1e6

    print()
    print(f"  {'method':<38}{'us/simulation':>14}{'speed-up':>10}{'max |dz|':>11}{'error ratio':>13}")
    print(f"  {'solve_ivp RK45 loop (default tol)':<38}{us_ivp:>14.1f}{1.0:>10.1f}{err_ivp:>11.2e}{1.0:>13.0f}")

    results = []
    for P in (32, 256):
        th = np.tile(theta, (P, 1))
        z = model.simulate_batch(th, exc)  # warm-up call, not timed
        err = float(np.max(np.abs(z - z_ref[None, :])))
        us = best_time(lambda th=th: model.simulate_batch(th, exc), args.repeats) / P * 1e6
        speed, eratio = us_ivp / us, err_ivp / err
        results.append((P, us, speed, err, eratio))
        print(f"  {f'simulate_batch, P = {P}':<38}{us:>14.2f}{speed:>10.0f}{err:>11.2e}{eratio:>13.0f}")

    # for information: the coarsest grid (1 RK4 step per sample, split at the reversals)
    th = np.tile(theta, (256, 1))
    z1 = model.simulate_batch(th, exc, substeps=1)
    err1 = float(np.max(np.abs(z1 - z_ref[None, :])))
    us1 = best_time(lambda: model.simulate_batch(th, exc, substeps=1), args.repeats) / 256 * 1e6
    print(f"  {'simulate_batch, P = 256, substeps = 1':<38}{us1:>14.2f}{us_ivp / us1:>10.0f}{err1:>11.2e}"
          f"{err_ivp / err1:>13.0f}")

    nthreads = numba.get_num_threads()
    if nthreads > 1:
        numba.set_num_threads(1)
        th = np.tile(theta, (256, 1))
        model.simulate_batch(th, exc)
        us1 = best_time(lambda: model.simulate_batch(th, exc), args.repeats) / 256 * 1e6
        numba.set_num_threads(nthreads)
        print(f"  {'simulate_batch, P = 256, 1 thread':<38}{us1:>14.2f}{us_ivp / us1:>10.0f}")

    substep_rule(model, args.repeats)

    print(f"  load average {os.getloadavg()[0]:.2f} at end (timings are only meaningful on an otherwise idle machine)")
    for P, _us, speed, _err, eratio in results:
        met = speed >= SPEED_GOAL and eratio >= ERROR_GOAL
        print(f"  goal (>= {SPEED_GOAL:.0f}x faster, >= {ERROR_GOAL:.0f}x smaller error), default grid, P = {P}: "
              f"{'MET' if met else 'NOT MET'} (speed-up {speed:.0f}x, error ratio {eratio:.0f}x)")


def substep_rule(model, repeats, P=32):
    """The phase rule alone (before) against the default rule (after), P simulations per call."""
    print()
    print(f"  substep rule, P = {P}: phase rule alone (before) vs the default (after), same run")
    print(f"  {'case':<30}{'substeps':>10}{'us/sim before':>15}{'us/sim after':>14}{'ratio':>7}"
          f"{'dz before':>11}{'dz after':>10}")
    cases = [("canonical (x0 = 1, 3 Hz)", CANONICAL_TRUTH, 1.0, 3.0), ("Table 6, x0 = 2, 5 Hz", TABLE6, 2.0, 5.0),
             ("Section 3.4, x0 = 2, 7 Hz", CANONICAL_TRUTH, 2.0, 7.0)]
    for label, params, x0, f in cases:
        exc = harmonic(x0, f)
        theta = model.params(params).to_array()
        rhs, damping = make_rhs(theta, 2 * math.pi * f, x0)
        z_ref = solve(rhs, damping, exc.t, method="LSODA", rtol=1e-10, atol=1e-12, max_step=exc.dt / 2)
        th = np.tile(theta, (P, 1))
        s_old, s_new = exc.default_substeps(), int(model.substeps_for(theta, exc)[0])
        errs, times = [], []
        for kw in ({"substeps": s_old}, {}):
            z = model.simulate_batch(th, exc, **kw)  # warm-up: builds and caches the grid
            errs.append(float(np.max(np.abs(z - z_ref[None, :]))))
            times.append(best_time(lambda kw=kw, th=th, exc=exc: model.simulate_batch(th, exc, **kw), repeats)
                         / P * 1e6)
        print(f"  {label:<30}{f'{s_old} -> {s_new}':>10}{times[0]:>15.2f}{times[1]:>14.2f}{times[1] / times[0]:>7.2f}"
              f"{errs[0]:>11.2e}{errs[1]:>10.2e}")
    # rows that need two grids: one call on both grids vs all rows on the larger grid
    exc = harmonic(2.0, 5.0)
    mixed = np.array([model.params(p).to_array() for p in (CANONICAL_TRUTH, TABLE6)] * (P // 2))
    s_rows = model.substeps_for(mixed, exc)
    model.simulate_batch(mixed, exc)
    t_mixed = best_time(lambda: model.simulate_batch(mixed, exc), repeats) / P * 1e6
    t_max = best_time(lambda: model.simulate_batch(mixed, exc, substeps=int(s_rows.max())), repeats) / P * 1e6
    print(f"  {'x0 = 2, 5 Hz, half canonical, half Table 6':<44} substeps {sorted(set(s_rows.tolist()))}: "
          f"{t_mixed:.2f} us/sim on their own grids, {t_max:.2f} all on {int(s_rows.max())}")


if __name__ == "__main__":
    main()
