"""Checks of a posterior run: effective sample size, R-hat, walkers, prior bounds, chain length.

This module holds the statistics that judge a run; the sampler, the report and
the sensitivity study use them, and it imports none of them.

Run checks (:func:`diagnose`)
-----------------------------
:func:`diagnose` runs every check on a run read back from its directory
(:func:`bayes_bw.report.load_run`) and returns one :class:`Diagnostic` each.
The checks and their thresholds:

* **ESS**: bulk and tail effective sample size at least :data:`MIN_ESS` (400)
  per coordinate, the value below which the Monte Carlo error of the interval
  ends is no longer small against the posterior sd (Vehtari et al. 2021
  recommend ESS > 400 for reliable R-hat and tail quantiles).
* **R-hat**: rank-normalised split R-hat at most :data:`MAX_RHAT` (1.01).
* **Walkers**: no walker with an acceptance fraction below :data:`STUCK_RATIO`
  (0.2) times the ensemble median, and none whose kept draws never change.
* **Prior bounds**: a coordinate is *piled at a bound* when its 90 % HDI ends
  closer to the bound than :data:`BOUND_EDGE` (5 %) of the HDI width. For a
  Gaussian posterior (HDI = mean +- 1.645 sd) that means the bound is within
  1.81 sd of the mean, where the prior cuts away more than 3.5 % of the mass
  the likelihood alone would put there.
* **Chain length**: at least :data:`MIN_TAU_MULTIPLE` (50) autocorrelation
  times (the rule of thumb of emcee's documentation for a trustworthy tau).
* **Sampler stopping rule** and **two-stage estimate**: as recorded by the run.
* **Predictive coverage**: at least :data:`MIN_PREDICTIVE_COVERAGE` (80 %) of
  the measured z inside the 90 % posterior-predictive band. For a correct
  model the fraction is about 0.9 with sd ``sqrt(0.09 / N)`` (0.012 for
  N = 667), so 80 % is far outside sampling variability: the model or the
  noise model does not describe the data.

Every number a check quotes comes from the run's files: the summary
(``summary.json``), the run attributes of ``posterior.nc`` (tau, acceptance,
stopping message), its kept draws, and ``estimate.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._format import pc, plain, short

__all__ = ["diagnose", "Diagnostic", "MIN_ESS", "MAX_RHAT", "STUCK_RATIO", "MIN_TAU_MULTIPLE", "BOUND_EDGE",
           "MIN_PREDICTIVE_COVERAGE"]


# ==========================================================================
# Run checks of a finished run (used by the report and `bayes-bw report`)
# ==========================================================================
#: Smallest acceptable bulk and tail ESS per coordinate.
MIN_ESS = 400.0
#: Largest acceptable rank-normalised split R-hat.
MAX_RHAT = 1.01
#: A walker is stuck below this fraction of the ensemble's median acceptance.
STUCK_RATIO = 0.2
#: The chain should be at least this many autocorrelation times long.
MIN_TAU_MULTIPLE = 50.0
#: A 90 % HDI ending closer than this fraction of its width to a prior bound is "piled at the bound".
BOUND_EDGE = 0.05
#: Warn when fewer measured z than this lie inside the 90 % predictive band.
MIN_PREDICTIVE_COVERAGE = 0.8


@dataclass
class Diagnostic:
    """One check of a run.

    Attributes
    ----------
    check : str
        Short name ("ESS", "R-hat", "walkers", "prior bounds", "chain length", ...).
    ok : bool
        The check passed.
    value : str
        What was measured, briefly.
    threshold : str
        The rule.
    message : str
        Plain-language explanation (and what to do, for a failed check).
    params : list of str
        The coordinates concerned.
    """

    check: str
    ok: bool
    value: str
    threshold: str
    message: str
    params: list = field(default_factory=list)


def _row(run, name: str) -> dict:
    return run.summary["params"][name]


def _ess_check(run) -> Diagnostic:
    low = []
    for n in run.names:
        r = _row(run, n)
        eb, et = float(r.get("ess_bulk", np.nan)), float(r.get("ess_tail", np.nan))
        if not (eb >= MIN_ESS and (not np.isfinite(et) or et >= MIN_ESS)):
            low.append((n, eb, et))
    worst = min(run.names, key=lambda n: min(float(_row(run, n).get("ess_bulk", np.inf)),
                                             float(_row(run, n).get("ess_tail", np.inf))))
    wr = _row(run, worst)
    value = f"min {min(wr.get('ess_bulk', np.nan), wr.get('ess_tail', np.nan)):.0f} ({worst})"
    if not low:
        return Diagnostic("ESS", True, value, f"bulk and tail ≥ {MIN_ESS:.0f}",
                          "Every coordinate has enough effectively independent draws for its mean, sd and "
                          "90 % interval.")
    parts = ", ".join(f"{n} (bulk {eb:.0f}, tail {et:.0f})" for n, eb, et in low)
    return Diagnostic(
        "ESS", False, value, f"bulk and tail ≥ {MIN_ESS:.0f}",
        f"Low effective sample size for {parts}: fewer than {MIN_ESS:.0f} effectively independent draws, so "
        "the posterior means, standard deviations and above all the ends of the 90 % intervals carry "
        "a large Monte Carlo error. Run the chain longer (raise --max-steps).",
        [n for n, _, _ in low])


def _rhat_check(run) -> Diagnostic:
    rh = {n: float(_row(run, n).get("r_hat", np.nan)) for n in run.names}
    worst = max(rh, key=lambda n: rh[n] if np.isfinite(rh[n]) else np.inf)
    value = f"max {rh[worst]:.3f} ({worst})"
    bad = [n for n in run.names if not rh[n] <= MAX_RHAT]
    if not bad:
        return Diagnostic("R-hat", True, value, f"≤ {MAX_RHAT:g}",
                          "The walkers agree: every coordinate has the same distribution in every walker "
                          "and in both halves of the chain.")
    parts = ", ".join(f"{n} ({rh[n]:.3f})" for n in bad)
    return Diagnostic(
        "R-hat", False, value, f"≤ {MAX_RHAT:g}",
        f"The walkers disagree for {parts}: R-hat above {MAX_RHAT:g} means the walkers have not yet mixed, so "
        "the summary may describe where the walkers started rather than the posterior. Run longer; if it "
        "persists, look for separate modes in the corner plot and the traces.", bad)


def _walker_check(run) -> Diagnostic:
    acc = np.asarray(run.attrs.get("acceptance", []), dtype=float)
    frozen = [int(w) for w in np.flatnonzero(np.all(np.ptp(run.draws, axis=1) == 0, axis=1))] \
        if run.draws.shape[1] > 1 else []
    threshold = f"acceptance ≥ {STUCK_RATIO:g} × median; every walker moves"
    if acc.size == 0:
        return Diagnostic("walkers", not frozen, "acceptance not recorded", threshold,
                          "The per-walker acceptance is not recorded in this run.")
    med = float(np.median(acc))
    low = [int(w) for w in np.flatnonzero(acc < STUCK_RATIO * med)]
    value = f"median {med:.2f}, min {np.min(acc):.2f} (walker {int(np.argmin(acc))})"
    bad = sorted(set(low) | set(frozen))
    if not bad:
        return Diagnostic("walkers", True, value, threshold,
                          f"Every walker accepts proposals at a rate close to the ensemble's (median {pc(med)}).")
    parts = []
    if low:
        shown = ", ".join(f"{w} ({pc(acc[w], 1)})" for w in low[:8]) + (", ..." if len(low) > 8 else "")
        parts.append(f"walker{'s' if len(low) > 1 else ''} {shown} accepted far fewer proposals than the "
                     f"ensemble's median {pc(med, 1)}")
    if frozen:
        shown = ", ".join(str(w) for w in frozen[:8]) + (", ..." if len(frozen) > 8 else "")
        parts.append(f"walker{'s' if len(frozen) > 1 else ''} {shown} did not move over the kept draws")
    return Diagnostic(
        "walkers", False, value, threshold,
        "Stuck walkers: " + "; ".join(parts) + ". A stuck walker keeps returning the same point and biases "
        "the summary toward it (it often sits in a region where the simulation barely stays finite, or in a "
        "separate low-probability mode). Rerun with another --seed or a start closer to the estimate.",
        [f"walker {w}" for w in bad])


def _bound_check(run) -> Diagnostic:
    bounds = run.prior_bounds()
    flat = run.draws.reshape(-1, run.draws.shape[-1])
    hits = []
    for i, n in enumerate(run.names):
        if n not in bounds:
            continue
        lo, hi, _ = bounds[n]
        r = _row(run, n)
        a, b = float(r["hdi_low"]), float(r["hdi_high"])
        w = b - a
        if not (np.isfinite(w) and w > 0):
            continue
        for side, bound, gap in (("lower", lo, a - lo), ("upper", hi, hi - b)):
            if gap < BOUND_EDGE * w:
                near = float(np.mean(np.abs(flat[:, i] - bound) <= BOUND_EDGE * w))
                hits.append((n, side, bound, gap, near, BOUND_EDGE * w))
    threshold = f"90\u202f% HDI ends ≥ {pc(BOUND_EDGE)} of its width from each bound"
    if not hits:
        return Diagnostic("prior bounds", True, "no bound reached", threshold,
                          "Every 90 % interval lies well inside its prior range: the priors do not cut the "
                          "posterior.")
    parts = [f"{n} at its {side} bound {n} = {short(bound)} (the 90 % HDI ends {plain(gap, 2)} from it; "
             f"{pc(near)} of the draws lie within {plain(edge, 2)} of it)"
             for n, side, bound, gap, near, edge in hits]
    names = sorted({h[0] for h in hits}, key=run.names.index)
    return Diagnostic(
        "prior bounds", False, f"{len(hits)} bound{'s' if len(hits) > 1 else ''} reached", threshold,
        "Posterior piled at a prior bound: " + "; ".join(parts) + ". The data favour values beyond the "
        "prior, so the interval there reflects the prior, not the data. Widen the prior "
        f"(--prior {names[0]}=LOW:HIGH) if such values are physically possible, or check the model.",
        names)


def _length_check(run) -> Diagnostic:
    tau = np.asarray(run.attrs.get("tau", []), dtype=float)
    n_steps = int(run.attrs.get("n_steps", 0))
    threshold = f"≥ {MIN_TAU_MULTIPLE:g} τ"
    if tau.size == 0 or not np.all(np.isfinite(tau)):
        return Diagnostic("chain length", False, f"{n_steps} steps, tau unknown", threshold,
                          "The autocorrelation time could not be estimated: the chain is far too short. "
                          "Run longer (raise --max-steps).")
    t = float(np.max(tau))
    mult = n_steps / t
    value = f"{n_steps} steps = {mult:.0f} τ (τ = {t:.1f} steps, {run.names[int(np.argmax(tau))]})"
    if mult >= MIN_TAU_MULTIPLE:
        return Diagnostic("chain length", True, value, threshold,
                          "The chain is long enough for a reliable autocorrelation time, burn-in and thinning.")
    return Diagnostic(
        "chain length", False, value, threshold,
        f"The chain ({n_steps} steps) is only {mult:.1f} autocorrelation times τ long (τ = {t:.1f} steps, "
        f"estimated after the burn-in); at least {MIN_TAU_MULTIPLE:g} are needed "
        "before the estimate of tau, and with it the burn-in, the thinning and the ESS, can be trusted (a short "
        "chain usually underestimates tau). Run longer (raise --max-steps).", list(run.names))


def _stopping_check(run) -> Diagnostic:
    ok = bool(run.attrs.get("converged", False))
    msg = str(run.attrs.get("message", ""))
    if ok:
        return Diagnostic("stopping rule", True, "met", "the sampler's rule", f"The sampler stopped because {msg}.")
    return Diagnostic("stopping rule", False, "not met", "the sampler's rule",
                      f"The sampler stopped before its convergence rule was met: {msg}.")


def _estimate_check(run) -> Diagnostic | None:
    est = run.estimate
    start = str(run.attrs.get("start", ""))
    if est is None:
        if start == "prior":
            return Diagnostic("two-stage estimate", False, "walkers started from the prior", "converged",
                              "The walkers started from prior draws (the two-stage estimate failed or was not "
                              "used), so the burn-in may be long; check the traces.")
        return None
    if est.get("converged") and start == "prior":
        return Diagnostic(
            "two-stage estimate", False, "converged; walkers started from the prior", "walkers start at it",
            f"The two-stage estimate converged ({est.get('message', '')}) but the walkers started from prior "
            "draws: the estimate lies outside the prior support (see the prior column of the summary), so the "
            "burn-in may be long and the posterior may sit against a bound. Check the traces, and widen the "
            "prior if the estimate is physically plausible.")
    if est.get("converged"):
        where = {"estimate": "in a ball around it", "point": "around a given point",
                 "walkers": "from given positions", "backend": "from a stored chain"}.get(start, start)
        return Diagnostic("two-stage estimate", True, "converged", "converged",
                          f"The two-stage estimate converged ({est.get('message', '')}); the walkers started "
                          f"{where}.")
    return Diagnostic(
        "two-stage estimate", False, "not converged", "converged",
        f"The two-stage estimate did not converge ({est.get('message', '')}); the walkers started from "
        f"{'prior draws' if start == 'prior' else start}, so check the traces for a long burn-in. Try other "
        "initial values (--m0, --n0).")


def _predictive_check(stats: dict | None) -> Diagnostic | None:
    if not stats or "coverage" not in stats:
        return None
    cov = stats["coverage"]
    threshold = f"≥ {pc(MIN_PREDICTIVE_COVERAGE)} inside (about 90\u202f% expected)"
    value = f"{pc(cov, 1)} of {stats['n']} samples inside"
    if cov >= MIN_PREDICTIVE_COVERAGE:
        return Diagnostic("predictive coverage", True, value, threshold,
                          "The measured z lie inside the 90 % posterior-predictive band about as often as the "
                          "noise model predicts.")
    return Diagnostic(
        "predictive coverage", False, value, threshold,
        f"Only {pc(cov)} of the measured z lie inside the 90 % posterior-predictive band: the model or the "
        "Eq. 15 noise model does not describe these data (look at the residuals over time below).")


def diagnose(run) -> list[Diagnostic]:
    """Check a run: ESS, R-hat, stuck walkers, prior bounds, chain length, stopping rule, two-stage
    estimate and posterior-predictive coverage (see the module notes for the rules).

    Parameters
    ----------
    run : RunRecord
        A run read with :func:`bayes_bw.report.load_run` (``bayes_bw.report.diagnose``
        also takes a run directory). Any object with the same attributes
        serves: ``names``, ``summary`` (``summary.json``), ``attrs`` (the run
        attributes of ``posterior.nc``), ``draws`` (shape (n_walkers, n_draws,
        ndim)), ``estimate`` (``estimate.json`` or None), ``prior_bounds()``
        and ``predictive_stats()``.

    Returns
    -------
    list of Diagnostic
        Every check, passed or failed; ``[d for d in diags if not d.ok]`` are the warnings.
    """
    out = [_ess_check(run), _rhat_check(run), _walker_check(run), _bound_check(run), _length_check(run),
           _stopping_check(run)]
    for extra in (_estimate_check(run), _predictive_check(run.predictive_stats())):
        if extra is not None:
            out.append(extra)
    return out
