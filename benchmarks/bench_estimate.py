"""Speed of the estimator on the canonical Section 3.4 case.

Run: ``python benchmarks/bench_estimate.py [--repeats 7] [--noise 0.05]``

Everything is measured in one run on the canonical case (present model, truth
c=0.05, m=0.6, alpha=1, beta=0.8, gamma=0.2, n=3; x = sin(2 pi 3 t), 200 Hz,
10 cycles, 667 samples; Eq. 15 noise on x and z, seed 1), after one warm-up
call (numba compilation, integration grid), best of ``--repeats`` calls:

* the input model (``input_model``: Fourier series, harmonics by the BIC);
* stages 1--2 (integral form, analytic Appendix A Jacobian), and as the
  baseline the same with scipy's finite-difference Jacobian ("2-point");
* the two-stage fit ``estimate(refine=False)`` with the input model given
  (stages 1--2 plus the E_z simulation and the covariance);
* the full estimate (three stages, default options), input model included;
* one simulation of the model (``simulate_batch`` with P = 1), the unit the
  output-error stage is made of.

The goal: the two-stage fit well under a second.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np
import scipy
from _machine import cpu_model  # benchmarks/_machine.py
from scipy import optimize

import bayes_bw
from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic, synthetic
from bayes_bw.estimate import EquationError, estimate, input_model


def timed(fn, repeats):
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def two_stage_core(data, exc, jac):
    """Stages 1-2 as in ``estimate(refine=False)``, with the Jacobian ``jac``."""
    model = GeneralizedBoucWen()
    ee = EquationError(model, exc, data.z)
    th1 = ee.stage1(0.4, 1.0)
    lo = np.array([model.default_bounds[k][0] for k in model.param_names])
    hi = np.array([model.default_bounds[k][1] for k in model.param_names])
    th1 = np.clip(th1, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
    return optimize.least_squares(ee.residual, th1, jac=ee.jacobian if jac == "analytic" else jac, method="trf",
                                  bounds=(lo, hi), x_scale="jac")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--noise", type=float, default=0.05)
    args = ap.parse_args()

    model = GeneralizedBoucWen()
    exc0 = harmonic(1.0, 3.0)
    data = synthetic(model, CANONICAL_TRUTH, exc0, noise=args.noise, seed=1)
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"bayes_bw {bayes_bw.__version__}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"numba {numba.__version__} ({numba.get_num_threads()} threads)")
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
          f"load average {load[0]:.2f}")
    print(f"case: present model, canonical truth, 3 Hz, {data.n_samples} samples, noise {args.noise:g}, "
          f"best of {args.repeats} after a warm-up\n")

    t_in, exc = timed(lambda: input_model(data), args.repeats)
    t_core, core = timed(lambda: two_stage_core(data, exc, "analytic"), args.repeats)
    t_fd, fd = timed(lambda: two_stage_core(data, exc, "2-point"), args.repeats)
    t_two, two = timed(lambda: estimate(data, refine=False, excitation=exc), args.repeats)
    t_full, full = timed(lambda: estimate(data), args.repeats)
    th = model.params(CANONICAL_TRUTH).to_array()[None, :]
    t_sim, _ = timed(lambda: model.simulate_batch(th, exc), max(args.repeats, 50))

    rows = [
        ("input model (Fourier, BIC harmonics)", t_in, ""),
        ("stages 1-2, analytic Jacobian", t_core, f"{core.nfev} evaluations"),
        ("stages 1-2, finite-difference Jacobian", t_fd, f"{fd.nfev} evaluations (baseline)"),
        ("estimate(refine=False): two-stage fit", t_two,
         f"+ E_z simulation, covariance; converged={two.converged}"),
        ("full estimate (3 stages, input model incl.)", t_full,
         f"{full.nfev} evaluations, converged={full.converged}, E_z={100 * full.E_z:.2f} %"),
        ("one simulation (simulate_batch, P = 1)", t_sim, ""),
    ]
    for label, t, note in rows:
        print(f"  {label:46s} {t * 1e3:9.2f} ms   {note}")
    print()
    print(f"  stages 1-2: analytic Jacobian {t_fd / t_core:.2f}x faster than finite differences")
    print(f"  full estimate = {t_full / t_sim:.0f} simulations; two-stage fit = {t_two / t_sim:.1f} simulations")
    print(f"  goal: two-stage fit well under a second -> {t_two * 1e3:.1f} ms "
          f"({'met' if t_two < 0.1 else 'NOT met'} at < 100 ms)")
    print(f"  two-stage estimate:  {two.params}")
    print(f"  full estimate:       {full.params}")


if __name__ == "__main__":
    main()
