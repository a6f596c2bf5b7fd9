"""Checks of a finished run (:func:`diagnose`), used by the report and ``bayes-bw report``.

Part of :mod:`bayes_bw.diagnostics`, whose module notes list the checks and
their thresholds; the chain statistics they quote are in
:mod:`bayes_bw.diagnostics.chains`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .._format import pc, plain, short
from ..input_model import INPUT_NOISE_FLOOR, relative_input_noise

__all__ = ["diagnose", "Diagnostic", "MIN_ESS", "MAX_RHAT", "STUCK_RATIO", "MIN_TAU_MULTIPLE", "BOUND_EDGE",
           "MIN_PREDICTIVE_COVERAGE", "INPUT_NOISE_FRACTION"]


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
#: Input noise (Eq. 15 level of the noise on x, from its fourth differences) above this fraction of
#: the sampled eps, under the conditional likelihood and an input model that does not average over
#: cycles, is reported: the noise reaches the likelihood as an error in the simulated z.
INPUT_NOISE_FRACTION = 0.25
#: ... and above :data:`~bayes_bw.input_model.INPUT_NOISE_FLOOR` (0.005), the level below which the
#: noise on x is negligible (the likelihood choice of the sampler uses the same level).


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


def _outside_why(run) -> str:
    """Why the estimate was not a start: the violated constraint (named) or prior bound, and the remedy."""
    note = str(run.attrs.get("start_note", "") or "")
    if "constraint " in note:
        active = run.attrs.get("constraints", "")
        other = " (e.g. --constraint bounded)" if active == "bouc-wen-stable" else ""
        return (f"{note[0].lower() + note[1:]}; choose another constraint set{other} if such values are "
                "physically possible")
    if note:
        return f"{note[0].lower() + note[1:]}; widen that prior (--prior NAME=LOW:HIGH) if the estimate is " \
               "physically plausible"
    return ("the estimate lies outside the prior support (see the prior column of the summary); widen the "
            "prior if the estimate is physically plausible")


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
            f"draws: {_outside_why(run)}, so the burn-in may be long and the posterior may sit against a bound. "
            "Check the traces.")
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


def _recorded_likelihood_name(attrs: dict) -> str | None:
    raw = attrs.get("likelihood")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return None
    return raw.get("name") if isinstance(raw, dict) and isinstance(raw.get("name"), str) else None


def _input_noise_check(run) -> Diagnostic | None:
    """Noise on x that a conditional likelihood does not propagate (non-periodic input model).

    The conditional likelihood simulates z from one input model built from the
    noisy x. A Fourier input model of a periodic record averages the noise over
    the cycles; a smoothing spline (or Savitzky-Golay filter) of a non-periodic
    record does not, and the remaining velocity error biases the posterior by
    many sd while every convergence check passes (measured: 19 sd in beta on a
    2 % swept sine). The check compares the Eq. 15 level of the noise on x,
    from its fourth differences (:func:`~bayes_bw.input_model.relative_input_noise`),
    with the sampled eps.
    """
    x_model = getattr(run, "x_model", None)
    data = getattr(run, "data", None)
    info = run.attrs.get("input_model")
    if x_model is None or data is None or not isinstance(info, dict):
        return None
    name = _recorded_likelihood_name(run.attrs) or "conditional"
    if name != "conditional":
        return None
    x = np.asarray(data.x, dtype=float)
    x_model = np.asarray(x_model, dtype=float)
    if x.shape != x_model.shape or x.size < 8:
        return None
    eps_x = relative_input_noise(x, x_model)
    row = run.summary.get("params", {}).get("eps") if isinstance(run.summary, dict) else None
    eps = row.get("mean") if isinstance(row, dict) else run.attrs.get("eps_fixed")
    try:
        eps = float(eps)
    except (TypeError, ValueError):
        return None
    method = str(info.get("method", ""))
    averaged = method == "fourier" or info.get("xdot") == "measured"
    threshold = (f"noise on x below {plain(INPUT_NOISE_FRACTION, 2)} eps (or {plain(INPUT_NOISE_FLOOR, 2)}), "
                 "unless the input model averages over cycles (Fourier) or the velocity is measured")
    value = f"noise on x ≈ {plain(eps_x, 3)} (fourth differences), eps = {plain(eps, 3)}, input model {method}"
    if averaged or eps_x < max(INPUT_NOISE_FLOOR, INPUT_NOISE_FRACTION * eps):
        if info.get("xdot") == "measured":
            why = "the velocity is measured"
        elif method == "fourier" and eps_x >= INPUT_NOISE_FLOOR:
            why = "the Fourier input model averages it over the cycles"
        else:
            why = "it is small beside eps"
        return Diagnostic("input noise", True, value, threshold,
                          f"The noise on the measured x does not bias this posterior: {why}.")
    return Diagnostic(
        "input noise", False, value, threshold,
        f"The measured x carries noise of about {plain(eps_x, 2)} (relative), which the conditional likelihood "
        f"does not propagate through this non-periodic ({method}) input model: the velocity error reaches the "
        "simulated z, and the posterior can be many sd from the truth with every other check passing. Treat "
        "the intervals as too narrow and biased; compare with `bayes-bw estimate DATA --bootstrap 20`, or use "
        "the errors-in-variables likelihood (bayes_bw.likelihood.eiv).", ["eps"])


def _innovation_check(run) -> Diagnostic | None:
    """The errors-in-variables run's posterior-predictive check of x and z (one step ahead).

    The filter predicts each ``(x~_k, z~_k)`` from the samples before it; at
    the posterior mean the normalised innovations (innovation over its
    predicted sd) are about independent standard normal when the model, the
    input prior and the Eq. 15 noise on x and z describe the record, so
    about 90 % of them lie within +-1.645, with sd ``sqrt(0.09 / N)`` (0.009
    for N = 1000). The rule is that of the z predictive check: at least
    :data:`MIN_PREDICTIVE_COVERAGE` (80 %) for x and for z.
    """
    raw = run.attrs.get("innovations")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return None
    if not isinstance(raw, dict) or not all(isinstance(raw.get(k), dict) for k in ("x", "z")):
        return None
    try:
        cov = {k: float(raw[k]["coverage"]) for k in ("x", "z")}
        ms = {k: float(raw[k]["mean_square"]) for k in ("x", "z")}
        n = int(raw["z"]["n"])
    except (KeyError, TypeError, ValueError):
        return None
    threshold = (f"≥ {pc(MIN_PREDICTIVE_COVERAGE)} of the x- and of the z-predictions inside their 90 % one-step "
                 "band (about 90 % expected)")
    value = (f"x {pc(cov['x'], 1)}, z {pc(cov['z'], 1)} inside of {n}; mean square of the normalised innovations "
             f"x {plain(ms['x'], 3)}, z {plain(ms['z'], 3)} (1 expected)")
    bad = [k for k in ("x", "z") if not cov[k] >= MIN_PREDICTIVE_COVERAGE]
    if not bad:
        return Diagnostic("x and z predictions", True, value, threshold,
                          "The filter's one-step-ahead predictions of the measured x and z (at the posterior mean) "
                          "miss about as often as the Eq. 15 noise and the input prior predict.")
    return Diagnostic(
        "x and z predictions", False, value, threshold,
        f"The filter's one-step-ahead predictions of {' and '.join(bad)} miss too often: the model, the input "
        "prior or the Eq. 15 noise on x and z does not describe this record.", ["eps"])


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
    # An errors-in-variables run's z predictive along the input model built from the noisy x leaves out
    # the input's uncertainty that the run's likelihood carries: its predictive check is the filter's.
    eiv = _recorded_likelihood_name(run.attrs) == "eiv"
    predictive = None if eiv else _predictive_check(run.predictive_stats())
    for extra in (_estimate_check(run), predictive, _input_noise_check(run), _innovation_check(run)):
        if extra is not None:
            out.append(extra)
    return out
