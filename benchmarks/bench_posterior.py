"""Benchmark: the posterior of the canonical case, compiled kernel against solve_ivp.

Run ``python benchmarks/bench_posterior.py`` (``--help`` for options). It prints
the machine, then

1. ``sample`` on the Section 3.4 case (x0 = 1, 3 Hz, 200 Hz, 10 cycles,
   eps = 5 % on x and z) for a few seeds, after a warm-up run that compiles the
   kernels: wall time of the sampling, of the whole call (two-stage start,
   post-processing, pointwise log-likelihood), steps, tau, the smallest bulk
   ESS and ESS per second of sampling wall time; and whether the goal
   "ESS bulk >= 1000 for every coordinate in <= 10 s wall" is met;
2. the same log-posterior with the model simulated by
   ``scipy.integrate.solve_ivp`` (RK45, default tolerances), run with the same
   sampler for a few hundred steps: seconds per ensemble step and the ratio to
   the compiled run measured in (1);
3. optionally (``--compare-moves``) tau and ESS per second of a few emcee move
   mixtures for a fixed number of steps started from the posterior;
5. optionally (``--kernel-ratio``) the sampler as it was before the
   log-likelihood moved into the compiled kernel (simulate the (W, N) array,
   then the Gaussian log density and its sum in numpy; the checks' tau by
   emcee's loop over walkers; arviz's numba ESS; the prior summed coordinate
   by coordinate) against today's (one compiled call that simulates and
   reduces; one batched FFT per coordinate; arviz's numpy ESS; the prior's
   constants summed once), alternating (the "before" run first, so it pays
   arviz's one-off numba compilation, as every command-line run does), same
   seeds, same process: sampling wall time of each, their ratio, and whether
   the chains are bit-identical (the sum's rounding differs: the order of the
   additions changes);
6. optionally (``--old-vs-new``, with ``--old-rev REV``) the sampler of git
   revision REV (default ``e676bf9``, before the compiled blocks of steps;
   extracted with ``git archive`` into a temporary folder) against this tree's,
   each in its own worker process, warmed up (kernels compiled, arviz
   imported), called in alternation on the same work: ``sample()`` of the
   bundled ``harmonic_3hz_5pct`` started at its two-stage estimate, seeds
   0..S-1, ``--repeats`` times. Printed per run: the sampling wall time
   (``wall_s``) and process CPU time, the CPU time of the call, the whole call, steps, tau, min bulk ESS, max
   R-hat, and whether the chain is bit-identical to the old one; then the
   new / old ratios (sampling CPU first: the main figure on a shared machine),
   how far the posterior means and sds of the two moved, the load average
   before and after, and where the new run's time goes (wall and CPU per part,
   one extra instrumented run). ``python benchmarks/bench_posterior.py
   --skip-main --old-vs-new`` is the whole comparison (about 2 minutes on the
   idle 2 cores); ``--thread-variant`` adds a third worker, this tree with
   the compiled blocks' kernel calls on the calling thread instead of the
   kernel's parallel region;
4. optionally (``--noise-study 0.01,0.05,0.1``) how much Eq. 15 noise on x and z
   the posterior tolerates: for each level and 5 seeds (the CSV alone, as in
   the test-suite), the largest |posterior mean - truth| / sd and the count of
   90 % HDIs that cover the truth (of 35; 25..35 is the 0.1 % binomial band).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import emcee
import numpy as np
from scipy.integrate import solve_ivp

from bayes_bw import CANONICAL_TRUTH, __version__, _arviz, harmonic, synthetic
from bayes_bw.diagnostics import integrated_time as batched_integrated_time
from bayes_bw.estimate import input_model
from bayes_bw.likelihood import LogPosterior, Prior
from bayes_bw.sampler import default_moves, sample


def machine() -> str:
    import numba
    from _machine import cpu_model  # benchmarks/_machine.py

    cpu = cpu_model()
    try:
        layer = numba.threading_layer()
    except ValueError:
        layer = "not initialised"
    try:
        load = "load average " + ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        load = "load average ?"
    return (f"{platform.node()} | {cpu} | {os.cpu_count()} logical cores, {load} | numba {numba.__version__} "
            f"({numba.get_num_threads()} threads, {layer} layer) | numpy {np.__version__} | emcee {emcee.__version__} "
            f"| Python {platform.python_version()} | bayes_bw {__version__}")


class SolveIvpLogPosterior(LogPosterior):
    """The same log-posterior, with the present model integrated by ``solve_ivp`` (RK45)."""

    def simulate(self, coords):
        th = np.atleast_2d(np.asarray(coords, dtype=float))[:, :6]
        exc = self.excitation
        vel = exc.velocity
        out = np.empty((th.shape[0], exc.n_samples))
        for i, (c, m, alpha, beta, gamma, n) in enumerate(th):
            def rhs(t, y, alpha=alpha, beta=beta, gamma=gamma, n=n):
                v = float(vel(t))
                z = y[0]
                p = abs(z) ** n
                return [alpha * v - (beta * abs(v) * np.sign(z) + gamma * v) * p]

            with np.errstate(all="ignore"):
                sol = solve_ivp(rhs, (exc.t[0], exc.t[-1]), [self.z0], t_eval=exc.t)
            if not sol.success or sol.y.shape[1] != exc.n_samples:
                out[i] = np.nan
                continue
            v = exc.xdot
            out[i] = sol.y[0] + c * np.abs(v) ** m * np.sign(v)
        return out

    def __call__(self, coords):
        arr = np.atleast_2d(np.asarray(coords, dtype=float))
        lp = self.prior(arr)
        ok = np.isfinite(lp)
        if np.any(ok):
            zsim = self.simulate(arr[ok])
            _, eps = self.split(arr[ok])
            lp[ok] = lp[ok] + np.sum(self._pointwise(zsim, eps), axis=1)
        lp[~np.isfinite(lp)] = -np.inf
        return lp


def run_compiled(data, seeds):
    rows = []
    for s in seeds:
        t0 = time.perf_counter()
        res = sample(data, seed=s, progress=False)
        total = time.perf_counter() - t0
        summ = res.summary()
        ess = float(summ["ess_bulk"].min())
        rows.append(dict(seed=s, wall=res.wall_s, total=total, steps=res.n_steps, tau=float(np.max(res.tau)),
                         ess=ess, rhat=float(summ["r_hat"].max()), per_step=res.wall_s / res.n_steps,
                         converged=res.converged))
        print(f"  seed {s}: {res.n_steps} steps x {res.n_walkers} walkers, tau {np.max(res.tau):.1f}, "
              f"sampling {res.wall_s:.2f} s (whole call {total:.2f} s), min ESS bulk {ess:.0f}, "
              f"max R-hat {summ['r_hat'].max():.4f}, ESS/s {ess / res.wall_s:.0f}, "
              f"{1e3 * res.wall_s / res.n_steps:.2f} ms/step", flush=True)
    return rows


_COMPILED = LogPosterior._add_log_likelihood
_BATCHED_TAU = batched_integrated_time
_WITHOUT_NUMBA = _arviz._without_numba
_PRIOR = Prior.__call__


def _numpy_log_likelihood(self, lp, coords):
    """The hot path before the compiled reduction: simulate (W, N), numpy log density, sum."""
    th, pars = self.split(coords)
    zsim = self.model.simulate_batch(th, self.excitation, z0=self.z0, substeps=self.substeps)
    return lp + np.sum(self.noise.log_density(self.z, zsim, pars), axis=1)


def _emcee_integrated_time(chain):
    """The autocorrelation time as the checks computed it before: emcee's loop over walkers."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(emcee.autocorr.integrated_time(chain, c=5, tol=0, quiet=True), dtype=float)


def _loop_prior(self, coords):
    """The prior as it was before: one BoundedPrior.logpdf per coordinate, summed."""
    coords = np.atleast_2d(np.asarray(coords, dtype=float))
    lp = np.zeros(coords.shape[0])
    for i, bp in enumerate(self.bounds.values()):
        lp += bp.logpdf(coords[:, i])
    lp[~self.in_support(coords)] = -np.inf
    return lp


def _use(before: bool):
    """Switch the hot path, the checks' tau, arviz's ESS path and the prior between the earlier code
    (``before``) and today's."""
    import contextlib

    from bayes_bw import _run, diagnostics

    LogPosterior._add_log_likelihood = _numpy_log_likelihood if before else _COMPILED
    tau = _emcee_integrated_time if before else _BATCHED_TAU
    diagnostics.integrated_time = _run.integrated_time = tau
    _arviz._without_numba = contextlib.nullcontext if before else _WITHOUT_NUMBA
    Prior.__call__ = _loop_prior if before else _PRIOR


def call_ratio(data, n_calls=300):
    """Per call of the log-posterior on 16 rows (one half-step): the fastest of ``n_calls`` interleaved
    calls of each path (the minimum is the least disturbed by other load on a shared machine)."""
    lp = LogPosterior.from_data(data)
    truth = np.r_[[CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")], 0.05]
    rows = truth * (1 + 0.002 * np.random.default_rng(0).standard_normal((16, truth.size)))
    best = {"before": np.inf, "now": np.inf}
    for _ in range(n_calls):
        for which in ("before", "now"):
            _use(which == "before")
            try:
                t0 = time.perf_counter()
                lp(rows)
                best[which] = min(best[which], time.perf_counter() - t0)
            finally:
                _use(False)
    r = best["now"] / best["before"]
    print(f"  one log-posterior call on 16 rows, fastest of {n_calls}: before {1e3 * best['before']:.3f} ms, "
          f"now {1e3 * best['now']:.3f} ms: now / before = {r:.2f}")
    return r


def kernel_ratio(data, seeds, repeats=2):
    """Sampling wall of the earlier sampler (numpy reduction, emcee's tau) and of today's, alternating."""
    call_ratio(data)
    walls = {"before": [], "now": []}
    for s in seeds:
        chains = {}
        for _ in range(repeats):
            for which in ("before", "now"):
                _use(which == "before")
                try:
                    res = sample(data, seed=s, progress=False)
                finally:
                    _use(False)
                walls[which].append(res.wall_s / res.n_steps)
                chains[which] = res.chain
                print(f"  seed {s} {which:6s}: {res.n_steps} steps, sampling {res.wall_s:.2f} s, "
                      f"{1e3 * res.wall_s / res.n_steps:.2f} ms/step, converged {res.converged}", flush=True)
        same = chains["before"].shape == chains["now"].shape and np.array_equal(chains["before"], chains["now"])
        diff = (float(np.max(np.abs(chains["before"] - chains["now"])))
                if chains["before"].shape == chains["now"].shape else float("nan"))
        print(f"  seed {s}: chains bit-identical: {same} (max abs difference {diff:.3g})")
    r = np.median(walls["now"]) / np.median(walls["before"])
    pairs = np.array(walls["now"]) / np.array(walls["before"])
    print(f"  median ms/step: before {1e3 * np.median(walls['before']):.2f}, now {1e3 * np.median(walls['now']):.2f}: "
          f"now / before = {r:.2f} (run by run: {', '.join(f'{v:.2f}' for v in pairs)})")
    return r


def run_solve_ivp(data, steps, n_walkers=32, seed=0):
    exc = input_model(data)
    lp_fast = LogPosterior.from_data(data, excitation=exc)
    lp_ivp = SolveIvpLogPosterior.from_data(data, excitation=exc)
    truth = np.r_[[CANONICAL_TRUTH[k] for k in ("c", "m", "alpha", "beta", "gamma", "n")], 0.05]
    d = float(lp_ivp(truth[None])[0] - lp_fast(truth[None])[0])
    print(f"  log-posterior at the truth: compiled {float(lp_fast(truth[None])[0]):.4f}, solve_ivp "
          f"{float(lp_ivp(truth[None])[0]):.4f} (difference {d:+.2e})")
    rng = np.random.default_rng(seed)
    p0 = truth * (1 + 0.002 * rng.standard_normal((n_walkers, truth.size)))
    saved = np.random.get_state()  # noqa: NPY002 -- emcee seeds from the global generator
    np.random.seed(seed)  # noqa: NPY002
    sampler = emcee.EnsembleSampler(n_walkers, truth.size, lp_ivp, moves=default_moves(), vectorize=True)
    np.random.set_state(saved)  # noqa: NPY002
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, steps, progress=False)
    wall = time.perf_counter() - t0
    return wall / steps


def compare_moves(data, steps, n_walkers=32, seed=0):
    """tau, acceptance and ESS per second of move mixtures, in the sampler's coordinates (scale-free), from
    posterior draws; the pilot's row includes its 200 steps in the wall time (its chain starts where the pilot
    ended)."""
    from bayes_bw import _run
    from bayes_bw.likelihood import SampledTarget
    from bayes_bw.sampler import _coordinates_of

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = sample(data, seed=seed, progress=False, log_likelihood=False, moves="ensemble")
    lp = ref.log_posterior
    target = SampledTarget(lp, _coordinates_of(lp, "scale-free"))
    flat = target.to_sampling(ref.flat_samples())
    mu, cov = flat.mean(axis=0), np.cov(flat.T)
    M = emcee.moves
    options = {
        "StretchMove (emcee default)": lambda p0: ([M.StretchMove()], p0, 0.0),
        "DE 0.8 + snooker 0.2 (moves='ensemble')": lambda p0: (_run.default_moves(), p0, 0.0),
        "DE 0.6 + snooker 0.2 + Stretch 0.2": lambda p0: ([(_run.DEMove(), 0.6), (_run.DESnookerMove(), 0.2),
                                                          (M.StretchMove(), 0.2)], p0, 0.0),
        "DE": lambda p0: ([_run.DEMove()], p0, 0.0),
        "KDE": lambda p0: ([M.KDEMove()], p0, 0.0),
        "pilot t 0.8 + DE 0.16 + snooker 0.04 (default)": lambda p0: _pilot_moves(target, p0, seed),
    }
    for name, make in options.items():
        p0 = np.random.default_rng(seed).multivariate_normal(mu, cov, n_walkers)
        moves, p0, pilot_wall = make(p0)
        s = _run.seeded_ensemble(n_walkers, target, moves, np.random.SeedSequence(seed + 1))
        t0 = time.perf_counter()
        s.run_mcmc(p0, steps, progress=False)
        wall = time.perf_counter() - t0 + pilot_wall
        burn = steps // 8
        tau = s.get_autocorr_time(discard=burn, tol=0)
        thin = max(1, int(tau.max() / 2))
        ess, rh = _arviz.ess_rhat(np.transpose(s.get_chain(discard=burn)[::thin], (1, 0, 2)))
        print(f"  {name:46s} tau {tau.max():6.1f} steps  acceptance {s.acceptance_fraction.mean():.2f}  "
              f"min ESS {ess.min():6.0f}  max R-hat {rh.max():.4f}  ESS/s {ess.min() / wall:6.1f}  ({wall:.1f} s)",
              flush=True)


def _pilot_moves(target, p0, seed):
    from bayes_bw import _run
    from bayes_bw._independence import run_pilot

    ss_run, ss_judge = np.random.SeedSequence(seed + 2).spawn(2)
    t0 = time.perf_counter()
    pilot = run_pilot(_run.seeded_ensemble(p0.shape[0], target, _run.default_moves(), ss_run), p0, ss_judge)
    print(f"    (pilot: {pilot.describe()})", flush=True)
    return pilot.moves(_run.default_moves()), pilot.positions, time.perf_counter() - t0


def noise_study(levels, seeds=5):
    import tempfile
    from pathlib import Path

    names = ("c", "m", "alpha", "beta", "gamma", "n")
    for eps in levels:
        truth = np.r_[[CANONICAL_TRUTH[k] for k in names], eps]
        cover_theta, cover_eps, z_theta, z_eps, ess_min, rhat_max = 0, 0, [], [], np.inf, 0.0
        t0 = time.perf_counter()
        for s in range(seeds):
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "d.csv"
                synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=eps, seed=1000 + s).to_csv(path)
                path.with_suffix(".json").unlink()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = sample(path, seed=s, progress=False, log_likelihood=False)
            summ = res.summary()
            z = (summ["mean"].to_numpy() - truth) / summ["sd"].to_numpy()
            inside = (summ["hdi_low"].to_numpy() <= truth) & (truth <= summ["hdi_high"].to_numpy())
            cover_theta += int(inside[:6].sum())
            cover_eps += int(inside[6])
            z_theta.append(np.abs(z[:6]).max())
            z_eps.append(z[6])
            ess_min = min(ess_min, float(summ["ess_bulk"].min()))
            rhat_max = max(rhat_max, float(summ["r_hat"].max()))
        print(f"  eps {eps:5.3f}: theta {cover_theta}/{6 * seeds} HDIs cover, max |z| {max(z_theta):.2f}; "
              f"eps {cover_eps}/{seeds} cover, z {np.round(z_eps, 2).tolist()}; min ESS {ess_min:.0f}, "
              f"max R-hat {rhat_max:.4f} ({time.perf_counter() - t0:.0f} s)", flush=True)


# --------------------------------------------------------------------------
# 6. the sampler of another revision against this tree's, in alternation
# --------------------------------------------------------------------------
#: A worker: reads "run SEED" / "split SEED" lines, answers one JSON line each. Imports only the public API,
#: which both revisions have.
_WORKER = r"""
import hashlib, json, os, sys, time, warnings
warnings.simplefilter("ignore")
import numpy as np
from bayes_bw import load_dataset
from bayes_bw.estimate import estimate
from bayes_bw.sampler import sample

if os.environ.get("BENCH_CALLING_THREAD"):  # the compiled blocks' kernel calls on the calling thread
    from bayes_bw import _run
    _run.PARALLEL_KERNEL = False
data = load_dataset("harmonic_3hz_5pct")
sample(data, seed=99, max_steps=300, progress=False)  # compile the kernels, import arviz
sample(data, start=estimate(data), seed=98, max_steps=1500, progress=False)  # the checks' code paths too
est = estimate(data)


def split_timers():
    # wall and CPU of the parts of one run, by wrapping the functions that do them
    import collections, functools
    acc = collections.defaultdict(lambda: [0.0, 0.0])
    def wrap(owner, name, label):
        f = getattr(owner, name)
        @functools.wraps(f)
        def w(*a, **k):
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return f(*a, **k)
            finally:
                e = acc[label]; e[0] += time.perf_counter() - t0; e[1] += time.process_time() - c0
        setattr(owner, name, w)
    from bayes_bw import _run, diagnostics, sampler as S
    from bayes_bw.likelihood import base, coordinates
    from bayes_bw.models import _kernels
    for k in ("loglik_rows", "loglik_batch"):
        if hasattr(_kernels, k):
            wrap(_kernels, k, "kernel (compiled calls)")
    if not hasattr(_run, "_advance"):  # (with the compiled blocks a replaced call would take the step-by-step loop)
        wrap(coordinates.SampledTarget, "__call__", "log-density call (kernel, prior, coordinates, glue)")
    try:
        from bayes_bw.likelihood import _compiled
    except ImportError:  # a revision without the compiled log-density: the Python pieces
        wrap(base.Prior, "__call__", "prior")
        wrap(coordinates.Coordinates, "from_sampling", "coordinates")
        wrap(coordinates.Coordinates, "log_jacobian", "coordinates")
    else:  # (a wrapped Prior.__call__ would send the call down the Python path)
        wrap(_compiled, "prepare", "compiled coordinates, prior, substep rule (prepare)")
        wrap(_compiled, "finish", "compiled sum of prior, likelihood, Jacobian (finish)")
    wrap(diagnostics.StoppingRule, "check", "convergence checks")
    wrap(_run._VectorAcceptance, "propose", "moves: propose (holds the log-density calls)")
    wrap(_run, "run_until_rule", "sampling: the chain (wall_s without the pilot)")
    try:
        from bayes_bw import _independence
    except ImportError:
        pass
    else:
        if hasattr(_independence, "run_pilot"):
            wrap(_independence, "run_pilot", "pilot: 200 steps of the ensemble moves, the t judged")
            wrap(_independence.IndependenceMove, "propose", "independence steps (holds their log-density calls)")
    _until[0] = _run.run_until_rule  # called by the CPU timer that sample() calls
    for k in ("_advance", "_draw", "_python_snooker_step", "_python_de_half"):  # the compiled blocks, where present
        if hasattr(_run, k):
            wrap(_run, k, {"_advance": "compiled blocks: DE half-steps with their log-density",
                           "_draw": "compiled blocks: the random draws",
                           "_python_snooker_step": "compiled blocks: snooker steps (numpy, log-density compiled)",
                           "_python_de_half": "compiled blocks: DE half-steps on the Python path"}[k])
    for n in ("kept_draws", "in_parameters", "_run_attrs", "_build_result"):
        wrap(S, n, "after sampling: burn-in, mapping, InferenceData")
    return acc


# the process CPU time of the sampling (run_until_rule, whose wall time is the result's wall_s), by wrapping the
# name sample() calls
import bayes_bw.sampler as _S
_until = [_S.run_until_rule]
_sampling_cpu = [0.0]
def _timed_until(*a, **k):
    c0 = time.process_time()
    try:
        return _until[0](*a, **k)
    finally:
        _sampling_cpu[0] = time.process_time() - c0
_S.run_until_rule = _timed_until
# ... and of the pilot (the default moves' first 200 steps, part of the sampling: its wall time is in wall_s)
_pilot_cpu = [0.0]
try:
    import bayes_bw._independence as _I
    _real_pilot = _I.run_pilot
except (ImportError, AttributeError):  # a revision without the pilot
    _I = None
else:
    def _timed_pilot(*a, **k):
        c0 = time.process_time()
        try:
            return _real_pilot(*a, **k)
        finally:
            _pilot_cpu[0] += time.process_time() - c0
    _I.run_pilot = _timed_pilot


def run(seed, acc=None):
    _pilot_cpu[0] = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    res = sample(data, start=est, seed=seed, progress=False)
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    summ = res.summary()
    out = dict(seed=seed, wall_s=res.wall_s, sampling_cpu=_sampling_cpu[0] + _pilot_cpu[0], total=total, cpu=cpu,
               steps=int(res.n_steps), tau=float(np.max(res.tau)),
               ess=float(summ["ess_bulk"].min()), rhat=float(summ["r_hat"].max()), converged=bool(res.converged),
               mean=summ["mean"].tolist(), sd=summ["sd"].tolist(),
               chain=hashlib.sha256(np.ascontiguousarray(res.chain).tobytes()).hexdigest()[:16])
    if acc is not None:
        out["split"] = {k: v for k, v in acc.items()}
    return out


print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    cmd, arg = line.split()
    if cmd == "run":
        print(json.dumps(run(int(arg))), flush=True)
    elif cmd == "split":
        acc = split_timers()
        print(json.dumps(run(int(arg), acc)), flush=True)
"""


class _Worker:
    def __init__(self, label: str, tree: str, calling_thread: bool = False):
        import subprocess
        import sys

        env = dict(os.environ, PYTHONPATH=tree, MPLBACKEND="Agg")
        env.pop("BENCH_CALLING_THREAD", None)
        if calling_thread:
            env["BENCH_CALLING_THREAD"] = "1"
        self.label = label
        self.proc = subprocess.Popen([sys.executable, "-c", _WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=env, cwd=tree)
        self._read()  # ready

    def _read(self) -> dict:
        import json

        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.label} worker exited (status {self.proc.wait()})")
        return json.loads(line)

    def ask(self, cmd: str, seed: int) -> dict:
        self.proc.stdin.write(f"{cmd} {seed}\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self):
        self.proc.stdin.close()
        self.proc.wait()


def _load() -> str:
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "?"


def old_vs_new(old_rev: str, seeds, repeats: int, thread_variant: bool = False):
    """``sample()`` of revision ``old_rev`` and of this tree, alternating, same seeds (part 6)."""
    import subprocess
    import tempfile
    from pathlib import Path

    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(here), "archive", "--format=tar", old_rev, "bayes_bw"],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        print(f"  old: git revision {old_rev} (extracted to a temporary folder); new: {here}")
        print(f"  case: load_dataset('harmonic_3hz_5pct'), start=estimate(data), seeds {list(seeds)}, "
              f"{repeats} repeat(s), old and new alternating, each in its own warmed-up process")
        print(f"  load average before: {_load()}", flush=True)
        workers = {"old": _Worker("old", tmp), "new": _Worker("new", str(here))}
        if thread_variant:
            workers["new-1t"] = _Worker("new-1t", str(here), calling_thread=True)
            print("  new-1t: this tree, the compiled blocks' kernel calls on the calling thread (no parallel region)")
        rows = {k: [] for k in workers}
        try:
            for rep in range(repeats):
                for s in seeds:
                    order = list(workers) if (rep + s) % 2 == 0 else list(workers)[::-1]
                    got = {k: workers[k].ask("run", s) for k in order}
                    for k in workers:
                        r = got[k]
                        rows[k].append(r)
                        same = "" if k == "old" else f", chain identical to old: {r['chain'] == got['old']['chain']}"
                        print(f"  seed {s} {k}: {r['steps']} steps, tau {r['tau']:.1f}, sampling {r['wall_s']:.2f} s "
                              f"wall {r['sampling_cpu']:.2f} s CPU ({r['cpu']:.2f} s CPU for the call), "
                              f"whole call {r['total']:.2f} s, "
                              f"min ESS bulk {r['ess']:.0f}, max R-hat {r['rhat']:.4f}, converged {r['converged']}"
                              f"{same}", flush=True)
            print(f"  load average after: {_load()}")
            if thread_variant:
                par_w = np.array([r["wall_s"] for r in rows["new-1t"]])
                par_c = np.array([r["sampling_cpu"] for r in rows["new-1t"]])
                old_w0 = np.array([r["wall_s"] for r in rows["old"]])
                old_c0 = np.array([r["sampling_cpu"] for r in rows["old"]])
                print(f"  new-1t / old: sampling CPU {', '.join(f'{v:.2f}' for v in par_c / old_c0)} (median "
                      f"{np.median(par_c / old_c0):.2f}), wall {', '.join(f'{v:.2f}' for v in par_w / old_w0)} "
                      f"(median {np.median(par_w / old_w0):.2f}); new-1t {par_w.min():.2f}-{par_w.max():.2f} s wall")
            old_w = np.array([r["wall_s"] for r in rows["old"]])
            new_w = np.array([r["wall_s"] for r in rows["new"]])
            old_c = np.array([r["cpu"] for r in rows["old"]])
            new_c = np.array([r["cpu"] for r in rows["new"]])
            old_sc = np.array([r["sampling_cpu"] for r in rows["old"]])
            new_sc = np.array([r["sampling_cpu"] for r in rows["new"]])
            print(f"  sampling CPU new / old, run by run: {', '.join(f'{v:.2f}' for v in new_sc / old_sc)}; "
                  f"median {np.median(new_sc / old_sc):.2f}  (the main figure: CPU time is less disturbed by load)")
            print(f"  sampling wall new / old, run by run: {', '.join(f'{v:.2f}' for v in new_w / old_w)}; "
                  f"median {np.median(new_w / old_w):.2f}")
            print(f"  CPU of the call new / old, run by run: {', '.join(f'{v:.2f}' for v in new_c / old_c)}; "
                  f"median {np.median(new_c / old_c):.2f}")
            print(f"  sampling wall: old {old_w.min():.2f}-{old_w.max():.2f} s, new {new_w.min():.2f}-{new_w.max():.2f}"
                  f" s; goal <= 3 s met by the new sampler in {int(np.sum(new_w <= 3.0))} of {new_w.size} runs")
            print(f"  sampling CPU: old {old_sc.min():.2f}-{old_sc.max():.2f} s, new {new_sc.min():.2f}-"
                  f"{new_sc.max():.2f} s; <= 3 s of CPU in {int(np.sum(new_sc <= 3.0))} of {new_sc.size} new runs")
            for s in seeds:
                o = next(r for r in rows["old"] if r["seed"] == s)
                n = next(r for r in rows["new"] if r["seed"] == s)
                dz = np.abs(np.array(n["mean"]) - np.array(o["mean"])) / np.array(o["sd"])
                rsd = np.array(n["sd"]) / np.array(o["sd"])
                print(f"  seed {s}: posterior means new vs old, largest |difference| / old sd {dz.max():.3f}; "
                      f"sd new / old {rsd.min():.3f}-{rsd.max():.3f}"
                      + (" (the same chain)" if n["chain"] == o["chain"] else ""))
            print("  where the new sampler's time goes (one instrumented run of seed 0; the wrappers add a little; "
                  "the parts nest: the log-density call holds the kernel, the prior and the coordinates):")
            r = workers["new"].ask("split", seeds[0])
            print(f"    seed {r['seed']}: {r['steps']} steps, sampling {r['wall_s']:.2f} s wall, whole call "
                  f"{r['total']:.2f} s wall, {r['cpu']:.2f} s CPU")
            for k, (w, c) in sorted(r["split"].items(), key=lambda kv: -kv[1][0]):
                print(f"    {k:55s} {w:6.2f} s wall  {c:6.2f} s CPU")
        finally:
            for w in workers.values():
                w.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="sample() runs (seeds 0..S-1)")
    ap.add_argument("--ivp-steps", type=int, default=200, help="ensemble steps of the solve_ivp run")
    ap.add_argument("--compare-moves", action="store_true", help="also measure a few move mixtures")
    ap.add_argument("--move-steps", type=int, default=4000, help="steps per move mixture")
    ap.add_argument("--noise-study", metavar="LEVELS", help="comma-separated Eq. 15 noise levels, e.g. 0.01,0.05")
    ap.add_argument("--skip-main", action="store_true", help="skip parts 1 and 2")
    ap.add_argument("--kernel-ratio", action="store_true",
                    help="also time the numpy log-likelihood (before) against the compiled one (now)")
    ap.add_argument("--threads", type=int, help="numba threads (default: numba's, one per core)")
    ap.add_argument("--old-vs-new", action="store_true",
                    help="also time the sampler of --old-rev against this tree's, alternating (part 6)")
    ap.add_argument("--old-rev", default="e676bf9", help="git revision of the old sampler (default e676bf9)")
    ap.add_argument("--repeats", type=int, default=2, help="repeats of every seed in part 6")
    ap.add_argument("--thread-variant", action="store_true",
                    help="part 6 also runs this tree with the blocks' kernel calls on the calling thread")
    args = ap.parse_args(argv)
    if args.threads:
        import numba

        numba.set_num_threads(args.threads)

    print("machine:", machine())
    data = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=2024)
    print("case: present model, x0 = 1, 3 Hz, 200 Hz, 10 cycles (667 samples), eps = 5 % on x and z, seed 2024")
    with warnings.catch_warnings():  # warm-up: compile the kernels, import arviz
        warnings.simplefilter("ignore")
        sample(data, seed=99, max_steps=100, progress=False)
    if args.old_vs_new:
        print(f"6. the sampler of {args.old_rev} (old) against this tree's (new):")
        old_vs_new(args.old_rev, list(range(args.seeds)), args.repeats, args.thread_variant)
    if args.kernel_ratio:
        print("5. the log-likelihood reduced in numpy (before) and in the compiled kernel (now):")
        kernel_ratio(data, range(args.seeds))
    if args.skip_main:
        if args.compare_moves:
            print(f"3. move mixtures, 32 walkers, {args.move_steps} steps from the posterior:")
            compare_moves(data, args.move_steps)
        if args.noise_study:
            print("4. Eq. 15 noise on x and z: coverage of the truth, 5 seeds per level:")
            noise_study([float(v) for v in args.noise_study.split(",")])
        return
    print("1. sample() with the compiled kernel (first compilation excluded):")
    rows = run_compiled(data, range(args.seeds))
    wall = np.array([r["wall"] for r in rows])
    ess = np.array([r["ess"] for r in rows])
    met = [r["ess"] >= 1000 and r["wall"] <= 10.0 for r in rows]
    print(f"  median sampling wall {np.median(wall):.2f} s, median min-ESS {np.median(ess):.0f}, "
          f"median ESS/s {np.median(ess / wall):.0f}")
    print(f"  goal (ESS bulk >= 1000 for every coordinate in <= 10 s wall): met in {sum(met)} of {len(met)} runs"
          + ("" if all(met) else " -- NOT MET on this machine"))
    per_step = float(np.median([r["per_step"] for r in rows]))
    print(f"2. the same likelihood on solve_ivp (RK45, default tolerances), {args.ivp_steps} steps x 32 walkers:")
    ivp = run_solve_ivp(data, args.ivp_steps)
    print(f"  solve_ivp {1e3 * ivp:.1f} ms/step, compiled {1e3 * per_step:.2f} ms/step: ratio {ivp / per_step:.0f}x")
    print(f"  a {int(np.median([r['steps'] for r in rows]))}-step run would take "
          f"{ivp * np.median([r['steps'] for r in rows]):.0f} s on solve_ivp")
    if args.compare_moves:
        print(f"3. move mixtures, 32 walkers, {args.move_steps} steps from the posterior:")
        compare_moves(data, args.move_steps)
    if args.noise_study:
        print("4. Eq. 15 noise on x and z: coverage of the truth, 5 seeds per level:")
        noise_study([float(v) for v in args.noise_study.split(",")])


if __name__ == "__main__":
    main()
