"""What moves the errors-in-variables filter's eps on the rail profile: one change at a time, at the truth.

Run ``nice -n 10 python benchmarks/eiv_rail_eps_sources.py [noise] [seeds]`` (defaults 0.01 and
16000,16001,16002,16003: the records of ``benchmarks/coverage_eiv.py --excitation rail --noise 0.01``).
For each record the reference is the filter the sampler builds (the default input prior, forcing and
update rule; the floors of :func:`bayes_bw.sampler.two_stage_and_floor`; q and the corner by maximum
marginal likelihood at the two-stage estimate). Each setting changes one thing:

* ``q at truth``: q refitted by maximum marginal likelihood at the truth;
* ``tiny floors``: the variance floors at 1e-7 (they bind nowhere);
* ``iterations 2``: the z-update iterated twice (posterior linearisation);
* ``prediction gh3``: the prediction's points from the 3-point Gauss--Hermite product rule;
* ``2nd-order forcing``: the forcing through a second-order Butterworth low-pass instead of a first-order
  one (``d f'/dt = -lam^2 f - sqrt(2) lam f' + w``, one more input state; q and the corner refitted at the
  truth by Nelder--Mead in their logarithms);
* ``linear truth``: a record of the same input and noise seed from the Bouc--Wen model with
  ``beta = gamma = 1e-4`` (z nearly ``alpha x``: the filter is nearly exact), its own filter with floors
  1e-7 and the start at the truth: the eps peak that sampling noise alone gives.

Printed per setting: the log-likelihood at the truth, the peak in eps of the log-likelihood at the true
model parameters (a parabola through 9 points on 0.9--1.1 times the true eps, in units of the truth),
and the mean of the squared normalised one-step innovations of x~ and of z~ (1 for a filter whose
predicted variances are right). One line per record and setting (kept in
``benchmarks/results/eiv_rail_eps_sources.txt``).
"""

from __future__ import annotations

import copy
import math
import sys
import warnings

import numpy as np
from scipy import optimize
from scipy.linalg import expm

from bayes_bw import CANONICAL_TRUTH, synthetic
from bayes_bw.excitation import rail_unevenness
from bayes_bw.likelihood import LogPosterior
from bayes_bw.likelihood.eiv import EIVLikelihood, point_set
from bayes_bw.likelihood.noise import SIGMA0_NOISE_REL
from bayes_bw.sampler import two_stage_and_floor

GRID = np.linspace(0.9, 1.1, 9)
RAIL = dict(duration=20, fs=200, band=(0.5, 10), rms=0.5, slope_db_per_decade=-30, seed=11)


def butterworth2_transition(a1, a2, dt, lam):
    """F, Q of the resonator forced through a second-order Butterworth low-pass (state x, xdot, xddot, f, f')."""
    n, d = a1.size - 1, 5
    A = np.zeros((n, d, d))
    A[:, 0, 1] = A[:, 1, 2] = A[:, 2, 3] = A[:, 3, 4] = 1.0
    A[:, 2, 1], A[:, 2, 2] = a1[:-1], a2[:-1]
    A[:, 4, 3], A[:, 4, 4] = -(lam**2), -math.sqrt(2.0) * lam
    M = np.zeros((n, 2 * d, 2 * d))
    M[:, :d, :d] = -A
    M[:, d - 1, 2 * d - 1] = 1.0
    M[:, d:, d:] = np.transpose(A, (0, 2, 1))
    E = expm(M * dt)
    F = np.transpose(E[:, d:, d:], (0, 2, 1))
    Q = F @ E[:, :d, d:]
    F[:, 0, 0], F[:, 1:, 0] = 1.0, 0.0
    return np.ascontiguousarray(F), np.ascontiguousarray(0.5 * (Q + np.transpose(Q, (0, 2, 1))))


def second_order(lik, exc, truth):
    """A copy of ``lik`` (first-order low-pass forcing) with the second-order forcing, q and corner at the truth."""
    a1, a2 = (lik._amfm_coef if lik.frequency in ("amfm", "sweep")
              else (-np.square(lik.omega), np.zeros(lik.omega.size)))
    out = copy.copy(lik)
    f = np.gradient(exc.xddot, lik.dt) - a2 * exc.xddot - a1 * exc.xdot
    fd = np.gradient(f, lik.dt)
    out.mu0 = np.r_[lik.mu0[:4], fd[0], lik.mu0[4]]
    P0 = np.zeros((6, 6))
    P0[:4, :4], P0[5, 5] = lik.P0[:4, :4], lik.P0[4, 4]
    P0[4, 4] = lik.P0[3, 3] * np.mean(fd**2) / np.mean(f**2)
    out.P0 = P0
    out._xi_p, out._w_p = point_set(5, "cubature")

    def nll(p):
        out._F, out._Q = butterworth2_transition(a1, a2, lik.dt, 2 * math.pi * 10 ** p[1])
        v = out._run(truth[None], q=10 ** p[0])[0][0]
        return -v if np.isfinite(v) else 1e300

    grid = [(lq, lf) for lf in np.log10([4, 6, 8, 10, 14, 20]) for lq in np.arange(8.0, 14.0)]
    start = grid[int(np.argmin([nll(g) for g in grid]))]
    res = optimize.minimize(nll, start, method="Nelder-Mead", options=dict(xatol=0.01, fatol=0.05))
    out._F, out._Q = butterworth2_transition(a1, a2, lik.dt, 2 * math.pi * 10 ** res.x[1])
    out.q = 10 ** res.x[0]
    return out, 10 ** res.x[1]


def measure(lik, truth) -> str:
    rows = np.tile(truth, (GRID.size, 1))
    rows[:, -1] *= GRID
    ll = lik.log_likelihood(rows)
    c = np.polyfit(GRID, ll, 2)
    inn = lik.innovations(truth)
    msx = np.mean(inn["x"][1:] ** 2 / inn["var_x"][1:])
    msz = np.mean(inn["z"][1:] ** 2 / inn["var_z"][1:])
    return f"ll(truth) {ll[GRID.size // 2]:.1f} eps peak {-c[1] / (2 * c[0]):.4f} ms x {msx:.3f} z {msz:.3f}"


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    noise = float(argv[0]) if argv else 0.01
    seeds = [int(s) for s in argv[1].split(",")] if len(argv) > 1 else [16000, 16001, 16002, 16003]
    truth = np.r_[list(CANONICAL_TRUTH.values()), noise]
    exc = rail_unevenness(**RAIL)
    warnings.simplefilter("ignore")
    for seed in seeds:
        data = synthetic("present", CANONICAL_TRUTH, exc, noise=noise, seed=seed)
        lp, _, est, eps_ref = two_stage_and_floor(LogPosterior.from_data(data), data, None)
        floors = dict(sigma0=lp.sigma0, sigma0_x=SIGMA0_NOISE_REL * eps_ref * float(np.sqrt(np.mean(data.x**2))))
        ref = EIVLikelihood(data, start=est, **floors)
        same = dict(start=est, q=ref.q, input_prior=ref.input_prior, frequency=ref.frequency, forcing=ref.forcing,
                    corner=ref.corner)
        print(f"{seed} reference ({ref.forcing}, corner {ref.corner / (2 * math.pi):.2f} Hz, q {ref.q:.3g}, "
              f"{ref.update_rule}): {measure(ref, truth)}", flush=True)
        at_truth = copy.copy(ref)
        at_truth.q = ref.fit_q(truth)[0]
        print(f"{seed} q at truth ({at_truth.q:.3g}): {measure(at_truth, truth)}", flush=True)
        tiny = EIVLikelihood(data, sigma0=1e-7, sigma0_x=1e-7, **same)
        print(f"{seed} tiny floors: {measure(tiny, truth)}", flush=True)
        print(f"{seed} iterations 2: {measure(EIVLikelihood(data, iterations=2, **floors, **same), truth)}",
              flush=True)
        print(f"{seed} prediction gh3: {measure(EIVLikelihood(data, prediction_rule='gh3', **floors, **same), truth)}",
              flush=True)
        if ref.corner is not None:
            lik2, hz = second_order(at_truth, exc, truth)
            print(f"{seed} 2nd-order forcing (corner {hz:.2f} Hz, q {lik2.q:.3g}): {measure(lik2, truth)}", flush=True)
        lin = dict(alpha=1.0, beta=1e-4, gamma=1e-4, n=2.0)
        dl = synthetic("bw", lin, exc, noise=noise, seed=seed)
        llin = EIVLikelihood(dl, "bw", start=dict(lin, eps=noise), sigma0=1e-7, sigma0_x=1e-7)
        print(f"{seed} linear truth ({llin.forcing}): {measure(llin, np.r_[list(lin.values()), noise])}", flush=True)


if __name__ == "__main__":
    main()
