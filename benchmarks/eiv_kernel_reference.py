"""Write the stored reference of the errors-in-variables filter kernel (``tests/data/eiv_kernel_reference.npz``).

Run once with the frozen kernel ``benchmarks/_eiv_kernels_v1.py`` (the one-row-
per-thread filter the SIMD-block kernel replaced): ``python
benchmarks/eiv_kernel_reference.py``. The file holds every input of
``filter_batch`` for a fixed-seed nonlinear case (a 2.5 s swept sine of the
Section 3.4 truth, 2 % Eq. 15 noise, seed 7, the resonator prior's ``F`` and
``Q``) and the kernel's outputs for three settings:

* ``present``: Eq. 6, cubature rules, pointwise output (totals, and the (4, N, 5)
  per-sample terms of rows ``PW_ROWS``);
* ``bw``: Eq. 2 on the same rows (c and m ignored), against z of an Eq. 2
  record on the same input (``zobs_bw``; x is the same);
* ``gh``: Eq. 6, Gauss--Hermite rules (gh3 prediction, gh5 update) and one
  iterated posterior-linearisation pass.

The rows spread over the prior box (small and large n and m, q from 30 to
3e4, so that many sigma points reverse inside an interval) and include one
that blows up (beta + gamma < 0) and one with a NaN parameter.
Every finite row is well conditioned: perturbing x~ and z~ by 1e-15
relative moves its log-likelihood by less than ``MAX_SENSITIVITY``
(checked here, stored as ``{setting}_sensitivity``), so that a kernel that
computes the same filter in another order of rounding agrees to far better
than the 1e-9 of ``tests/test_eiv.py``. (Rows with a large ``c`` and small ``m`` and
``n``, e.g. ``(0.2, 0.25, 2, 1.5, -0.5, 0.7)``, were not: the slopes of
``|xdot|^m`` and ``|z_BW|^n`` are unbounded at 0, and their log-likelihoods
moved by 1e-7 to 1e-2 under such perturbations, or between two compilations
of this same kernel.)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _eiv_kernels_v1 as v1  # noqa: E402

from bayes_bw import CANONICAL_TRUTH, swept_sine, synthetic  # noqa: E402
from bayes_bw.likelihood.eiv import EIVLikelihood, point_set  # noqa: E402
from bayes_bw.models._kernels import BOUC_WEN, PRESENT  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "eiv_kernel_reference.npz"


def inputs():
    data = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 8.0, 2.5, 200.0), noise=0.02, seed=7)
    lik = EIVLikelihood(data, q=300.0, start=dict(CANONICAL_TRUTH, eps=0.02))
    truth = np.array(list(CANONICAL_TRUTH.values()))
    rng = np.random.default_rng(11)
    rows = truth * (1 + 0.05 * rng.standard_normal((8, 6)))
    rows = np.vstack([
        rows,
        [0.05, 0.3, 1.0, 0.8, 0.2, 3.0],     # small m
        [0.01, 1.8, 0.5, 0.1, 0.3, 6.0],      # large m and n
        [0.05, 0.6, 20.0, -10.0, 1.0, 2.0],   # beta + gamma < 0: z_BW blows up
        [0.05, np.nan, 1.0, 0.8, 0.2, 3.0],   # NaN parameter
    ])
    npar = rows.shape[0]
    eps = np.full(npar, 0.02)
    eps[:4] = [0.01, 0.03, 0.05, 0.002]
    q = np.full(npar, 300.0)
    q[4:8] = [30.0, 3.0e3, 3.0e4, 1.0e4]
    bw = synthetic("bw", {k: CANONICAL_TRUTH[k] for k in ("alpha", "beta", "gamma", "n")},
                   swept_sine(1.0, 8.0, 2.5, 200.0), noise=0.02, seed=7)
    return dict(thetas=np.ascontiguousarray(rows), eps=eps, q=q, F=lik._F, Q=lik._Q, xobs=lik._x, zobs=lik._z,
                zobs_bw=np.ascontiguousarray(bw.z, dtype=float),
                dt=np.float64(lik.dt), mu0=lik.mu0, p0=lik.P0, sx0=np.float64(lik.sigma0_x),
                sz0=np.float64(lik.sigma0))


def run(kernel, d, code, rules, iterations, pointwise):
    z = d["zobs_bw"] if code == BOUC_WEN else d["zobs"]
    xi_p, w_p = point_set(3, rules[0])
    xi_u, w_u = point_set(2, rules[1])
    with np.errstate(all="ignore"):
        return kernel(code, d["thetas"], d["eps"], d["q"], d["F"], d["Q"], d["xobs"], z, float(d["dt"]),
                      d["mu0"], d["p0"], float(d["sx0"]), float(d["sz0"]), xi_p, w_p, xi_u, w_u, iterations,
                      pointwise)


#: Rows whose per-sample terms are stored (the file stays small).
PW_ROWS = np.array([0, 6, 9, 10])
SETTINGS = {"present": (PRESENT, ("cubature", "cubature"), 0, True),
            "bw": (BOUC_WEN, ("cubature", "cubature"), 0, False),
            "gh": (PRESENT, ("gh3", "gh5"), 1, False)}


#: Largest relative change of a finite row's log-likelihood under 1e-15 relative perturbations of the data.
MAX_SENSITIVITY = 1e-10


def sensitivity(d, code, rules, it, base, repeats=4):
    rng = np.random.default_rng(0)
    worst = np.zeros(base.size)
    for _ in range(repeats):
        p = dict(d)
        for k in ("xobs", "zobs", "zobs_bw"):
            p[k] = d[k] * (1 + 1e-15 * rng.standard_normal(d[k].size))
        with np.errstate(invalid="ignore"):
            worst = np.maximum(worst, np.abs(run(v1.filter_batch, p, code, rules, it, False)[0] / base - 1))
    return worst


def main():
    d = inputs()
    out = dict(d)
    for name, (code, rules, it, pw) in SETTINGS.items():
        total, ll = run(v1.filter_batch, d, code, rules, it, pw)
        sens = sensitivity(d, code, rules, it, total)
        fin = np.isfinite(total)
        assert np.all(sens[fin] < MAX_SENSITIVITY), (name, sens)
        out[f"{name}_total"] = total
        out[f"{name}_sensitivity"] = sens
        if pw:
            out[f"{name}_ll"] = ll[PW_ROWS]
        print(name, total, "sensitivity", sens.max(where=fin, initial=0.0))
    np.savez_compressed(OUT, **out)
    print("wrote", OUT, OUT.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
