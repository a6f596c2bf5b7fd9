"""Joint posterior of several records: one parameter set, one noise level per record.

The paper fits each excitation frequency separately and finds different
parameter sets (Table 5). :class:`JointLogPosterior` asks the opposite
question: can a *single* theta explain several records at once? Its
coordinates are ``theta`` (the model's k parameters, shared) followed by
``eps_1 .. eps_D`` (the Eq. 15 noise level of each record), and

.. math:: \\log p(\\theta, \\varepsilon_{1..D} \\mid \\text{data}) =
          \\log p(\\theta) + \\sum_d \\bigl[\\log p(\\varepsilon_d)
          + \\log L_d(\\theta, \\varepsilon_d)\\bigr] + \\text{const},

with ``L_d`` the Eq. 15 likelihood of record d (its own input model and
variance floor): conditional on that input model
(:class:`bayes_bw.likelihood.LogPosterior`) or errors-in-variables
(:class:`bayes_bw.likelihood.eiv_target.EIVPosterior`, the filter's marginal
likelihood of ``(x~_d, z~_d)`` with the record's own input prior and q),
chosen per record by the rule of :func:`bayes_bw.sampler.sample`
(``likelihood=``, :func:`~bayes_bw.likelihood.selection.choose_likelihood`). A theta that
serves all records gives every ``eps_d`` near the noise level of that record;
a misfit shows up as inflated ``eps_d`` and as an E_z (Eq. 16) above that of
the per-record fits.

:func:`sample_joint` samples it with the same moves (by default the pilot's
mixture, the pilot run after the pre-burn), stopping rule, burn-in and
thinning as :func:`bayes_bw.sampler.sample`.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import emcee
import numpy as np

from . import _arviz
from ._run import (
    KeptDraws,
    RunLog,
    default_moves,
    in_parameters,
    kept_draws,
    moves_with_weights,
    run_until_rule,
    seeded_ensemble,
)
from ._validation import MAX_SEED, as_int
from .data import relative_error_Ez
from .diagnostics import StoppingRule, late_walkers, stranded_walkers
from .exceptions import ConvergenceWarning
from .likelihood import (
    DEFAULT_CONSTRAINTS,
    Coordinates,
    LogDensity,
    LogPosterior,
    SampledTarget,
    as_dataset,
    default_coordinates,
    default_sigma0,
)
from .likelihood.eiv_target import EIVPosterior
from .likelihood.selection import check_likelihood, choose_likelihood
from .models import get_model
from .results import PosteriorDraws
from .sampler import check_moves, default_pilot

__all__ = ["JointLogPosterior", "JointPosteriorResult", "PreBurn", "sample_joint", "RESEED_GAP"]

#: Log-posterior units below the best walker beyond which the pre-burn re-seeds a walker
#: (:func:`sample_joint`, module notes there).
RESEED_GAP = 20.0
#: Rounds of the pre-burn at most.
RESEED_ROUNDS = 4


class JointLogPosterior(LogDensity):
    """Log-posterior of several records with a shared theta and one eps per record.

    Parameters
    ----------
    components : sequence of LogPosterior or EIVPosterior
        One per record, all of the same model, each sampling its own eps
        (``eps`` not fixed); conditional and errors-in-variables components
        may be mixed (each record's log-likelihood is its own). The theta prior and constraints are those of the
        first component; each record's eps prior is its own.

    Attributes
    ----------
    names : tuple of str
        ``theta`` names, then ``eps_1 .. eps_D`` (``eps_<label>`` with ``labels``).
    ndim : int
        ``k + D``.

    Examples
    --------
    >>> from bayes_bw import load_dataset
    >>> from bayes_bw.likelihood import LogPosterior
    >>> lps = [LogPosterior.from_data(load_dataset(n)) for n in ("table5_3hz", "table5_5hz")]
    >>> jl = JointLogPosterior(lps, labels=("3hz", "5hz"))
    >>> jl.names[-2:]
    ('eps_3hz', 'eps_5hz')
    """

    def __init__(self, components: Sequence[LogPosterior], labels: Sequence[str] | None = None):
        comps = list(components)
        if len(comps) < 1:
            raise ValueError("components must hold at least one LogPosterior")
        for i, c in enumerate(comps):
            if not isinstance(c, (LogPosterior, EIVPosterior)):
                raise TypeError(f"components[{i}] must be a LogPosterior or an EIVPosterior, got {type(c).__name__}")
            if c.prior.eps_fixed is not None:
                raise ValueError(f"components[{i}] fixes eps={c.prior.eps_fixed!r}; the joint posterior samples "
                                 "one eps per record")
            if c.model.name != comps[0].model.name:
                raise ValueError(f"components[{i}] is of model {c.model.name!r}, components[0] of "
                                 f"{comps[0].model.name!r}; all must share the model")
        if labels is None:
            labels = [str(i + 1) for i in range(len(comps))]
        labels = [str(s) for s in labels]
        if len(labels) != len(comps) or len(set(labels)) != len(labels):
            raise ValueError(f"labels must be {len(comps)} distinct strings, got {labels}")
        self.components = comps
        self.labels = tuple(labels)
        self.model = comps[0].model
        self.prior = comps[0].prior
        self.param_names = tuple(self.prior.param_names)
        self._k = len(self.param_names)
        self.names = self.param_names + tuple(f"eps_{s}" for s in labels)

    @property
    def n_records(self) -> int:
        return len(self.components)

    def component_coords(self, coords, d: int) -> np.ndarray:
        """Coordinates of record ``d`` (``theta, eps_d``), shape (W, k + 1)."""
        arr = np.atleast_2d(np.asarray(coords, dtype=float))
        return np.column_stack([arr[:, : self._k], arr[:, self._k + d]])

    def log_prior(self, coords) -> np.ndarray:
        """Log prior of each row, shape (W,): theta's prior plus every record's eps prior."""
        arr = np.atleast_2d(np.asarray(coords, dtype=float))
        lp = self.prior(self.component_coords(arr, 0))
        for d in range(1, self.n_records):
            lp = lp + self.components[d].prior.bounds["eps"].logpdf(arr[:, self._k + d])
        lp[~np.isfinite(lp)] = -np.inf
        return lp

    def log_likelihood_pointwise(self, coords) -> list[np.ndarray]:
        """Per record, the pointwise log-likelihood, a list of arrays of shape (W, N_d)."""
        return [c.log_likelihood_pointwise(self.component_coords(coords, d)) for d, c in enumerate(self.components)]

    def _add_log_likelihood(self, lp, coords) -> np.ndarray:
        for d, c in enumerate(self.components):
            lp = lp + c.log_likelihood(self.component_coords(coords, d))
        return lp

    def simulate(self, theta) -> list[np.ndarray]:
        """Simulated z of each record at ``theta`` rows, a list of arrays of shape (W, N_d)."""
        th = np.atleast_2d(np.asarray(theta, dtype=float))[:, : self._k]
        return [c.simulate(th) for c in self.components]

    def __repr__(self) -> str:
        return (f"JointLogPosterior(model={self.model.name!r}, records={list(self.labels)}, "
                f"n_samples={[c.n_samples for c in self.components]})")


@dataclass(eq=False)
class JointPosteriorResult(PosteriorDraws):
    """Result of :func:`sample_joint`.

    Attributes
    ----------
    idata : arviz.InferenceData
        Posterior draws of ``names``; ``observed_data.z`` and
        ``log_likelihood.z`` are the records concatenated in order
        (``record_slices`` gives each record's part).
    names : tuple of str
    log_posterior : JointLogPosterior
    chain : ndarray, shape (n_steps, n_walkers, ndim)
    tau : ndarray, shape (ndim,)
    burn, thin, n_steps, n_walkers : int
    converged : bool
    message : str
    wall_s : float
    estimates : list
        The per-record two-stage estimates (the start).
    record_slices : list of slice
    pre_burn : PreBurn
        What the pre-burn before the chain did (walkers re-seeded out of low modes).
    likelihood_choices : list of LikelihoodChoice
        Each record's likelihood and why (as :func:`bayes_bw.sampler.sample` chooses it).
    """

    idata: Any
    names: tuple
    log_posterior: JointLogPosterior
    chain: np.ndarray
    tau: np.ndarray
    burn: int
    thin: int
    n_steps: int
    n_walkers: int
    converged: bool
    message: str
    wall_s: float
    estimates: list = field(default_factory=list)
    record_slices: list = field(default_factory=list)
    datasets: list = field(default_factory=list)
    pre_burn: Any = None
    likelihood_choices: list = field(default_factory=list)

    @property
    def labels(self) -> tuple:
        return self.log_posterior.labels

    @property
    def model(self):
        return self.log_posterior.model

    def E_z(self, theta=None) -> dict:
        """Eq. 16 of each record at ``theta`` (default: the posterior mean), ``label -> fraction``."""
        th = self.posterior_mean().to_array() if theta is None else self.model.params(theta).to_array()
        sims = self.log_posterior.simulate(th[None, :])
        out = {}
        for lab, c, zs in zip(self.labels, self.log_posterior.components, sims):
            out[lab] = relative_error_Ez(c.z, zs[0]) if np.all(np.isfinite(zs)) else math.inf
        return out

    def likelihood_lines(self) -> list[str]:
        """One line per record: its label and likelihood choice (as ``bayes-bw sample`` prints it)."""
        return [f"{lab}: {c.line()}" for lab, c in zip(self.labels, self.likelihood_choices)]

    def __repr__(self) -> str:
        return (f"JointPosteriorResult(model={self.model.name!r}, records={list(self.labels)}, "
                f"n_steps={self.n_steps}, tau={np.max(self.tau):.1f}, converged={self.converged})")


def _joint_least_squares(jl: JointLogPosterior, starts) -> np.ndarray | None:
    """The theta minimising ``sum_d E_z,d^2`` (Eq. 16 of every record), from the best of ``starts``."""
    from scipy.optimize import least_squares

    norms = [float(np.linalg.norm(c.z)) for c in jl.components]

    def resid(th):
        out = []
        for c, nz, zs in zip(jl.components, norms, jl.simulate(th[None, :])):
            zs = zs[0]
            if np.all(np.isfinite(zs)):
                out.append((c.z - zs) / nz)
            else:  # a blow-up costs more than any finite misfit
                out.append(np.full(c.n_samples, 1e3 / math.sqrt(c.n_samples)))
        return np.concatenate(out)

    lo, hi = jl.prior.low[: len(jl.param_names)], jl.prior.high[: len(jl.param_names)]
    x0 = min(starts, key=lambda th: float(np.sum(resid(th) ** 2)))
    x0 = np.clip(x0, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
    try:
        with np.errstate(all="ignore"):
            fit = least_squares(resid, x0, bounds=(lo, hi), x_scale="jac", max_nfev=200)
    except (ValueError, np.linalg.LinAlgError):
        return None
    return fit.x if np.all(np.isfinite(fit.x)) else None


@dataclass
class PreBurn:
    """The pre-burn of :func:`sample_joint`: rounds of ``steps_per_round`` steps, discarded.

    ``reseeded[r]`` walkers were moved after round r, out of local modes whose
    median log-posterior lay more than ``gap`` below the best walker's;
    ``spread[r]`` is the highest minus the lowest walker level of round r
    (:func:`bayes_bw.diagnostics.stranded_walkers`), ``low_levels[r]`` the
    levels of the moved walkers relative to the best (negative numbers).
    """

    steps_per_round: int = 0
    gap: float | None = None
    reseeded: list = field(default_factory=list)
    spread: list = field(default_factory=list)
    low_levels: list = field(default_factory=list)

    @property
    def steps(self) -> int:
        return self.steps_per_round * len(self.spread)

    @property
    def n_reseeded(self) -> int:
        return int(sum(self.reseeded))

    def to_dict(self) -> dict:
        return {"steps": self.steps, "steps_per_round": self.steps_per_round, "gap": self.gap,
                "reseeded": [int(v) for v in self.reseeded], "spread": [float(v) for v in self.spread],
                "low_levels": [[float(x) for x in v] for v in self.low_levels]}

    def sentence(self) -> str:
        """One sentence for the run's message ('' when no walker was moved)."""
        if not self.n_reseeded:
            return ""
        lows = [x for v in self.low_levels for x in v]
        return (f"pre-burn ({self.steps} steps, discarded) moved {self.n_reseeded} walker(s) that stayed "
                f"{-max(lows):.0f} to {-min(lows):.0f} log-posterior units below the best walker (gap > "
                f"{self.gap:g}; in lower local modes, or still climbing from a start far out); the chain samples "
                f"the highest mode found")


def _pre_burn(target, u: np.ndarray, moves, seed_seq: np.random.SeedSequence, *, steps: int, gap: float | None,
              rounds: int = RESEED_ROUNDS) -> tuple[np.ndarray, PreBurn]:
    """Rounds of ``steps`` steps; after each, walkers stranded more than ``gap`` below the best are re-seeded.

    A stranded walker (:func:`bayes_bw.diagnostics.stranded_walkers`) is moved
    next to a random walker of the rest (:func:`_reseed`). The rounds stop at
    the first one that strands no walker, at most ``rounds``.

    Why a gap of 20 (:data:`RESEED_GAP`): walkers of one mode in equilibrium
    have the same median log-posterior to within a few units (for a Gaussian
    mode of d dimensions, the maximum minus half the median of a chi-square
    with d degrees of freedom: 4.2 below at d = 9), so a walker 20 below is in
    another mode or still climbing. A mode whose typical log-posterior lies 20
    below holds about ``exp(-20)`` of the mass of the best one times the ratio
    of their volumes: to matter it would need each of 9 coordinates about 9
    times wider (``exp(20 / 9)``). Modes closer than the gap keep their
    walkers and show as an unconverged chain.
    """
    info = PreBurn(steps_per_round=int(steps), gap=gap)
    if gap is None or steps < 2:
        return u, info
    ss_rounds = seed_seq.spawn(rounds + 1)
    rng = np.random.default_rng(ss_rounds[-1])
    for r in range(rounds):
        sampler = seeded_ensemble(u.shape[0], target, moves, ss_rounds[r])
        u = np.array(sampler.run_mcmc(emcee.State(u), steps, progress=False).coords)
        lp = sampler.get_log_prob()
        bad, spread = stranded_walkers(lp, gap)
        info.spread.append(spread)
        good = np.setdiff1d(np.arange(u.shape[0]), bad)
        if not bad or good.size < 3:
            info.reseeded.append(0)
            info.low_levels.append([])
            break
        level = np.median(lp[lp.shape[0] // 2:], axis=0)
        info.low_levels.append([float(level[w] - level.max()) for w in bad])
        info.reseeded.append(len(bad))
        u = _reseed(target, u, bad, good, rng)
    return u, info


def _reseed(target, u: np.ndarray, bad, good: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``u`` with each walker of ``bad`` moved next to one of ``good`` (finite log-posterior).

    The jitter is a tenth of the difference of two good walkers plus a Gaussian of
    1e-3 of the good walkers' sd in every coordinate: the difference alone would keep
    the moved walkers in the affine span of the good ones, a degenerate ensemble
    when those are fewer than ndim + 1.
    """
    u = u.copy()
    sd = np.std(u[good], axis=0)
    sd = np.where(sd > 0, sd, 1e-8 * (1 + np.abs(np.mean(u[good], axis=0))))
    for w in bad:
        for _ in range(100):
            donor, a, b = rng.choice(good, 3, replace=False)
            cand = u[donor] + 0.1 * (u[a] - u[b]) + 1e-3 * sd * rng.standard_normal(u.shape[1])
            if np.isfinite(target(cand[None, :])[0]):
                u[w] = cand
                break
        else:
            raise RuntimeError("could not re-seed a stranded walker with a finite log-posterior")
    return u


def _label(data, i: int) -> str:
    name = getattr(data, "name", "") or ""
    return name if name else str(i + 1)


def sample_joint(datasets: Sequence, model="present", *, labels: Sequence[str] | None = None,
                 priors: Mapping | None = None, constraints=DEFAULT_CONSTRAINTS,
                 estimate_options: Mapping | None = None,
                 n_walkers: int | None = None, moves=None, seed: int | None = 0, max_steps: int = 20000,
                 check_every: int = 100, n_tau: float = 50.0, tau_rtol: float = 0.05,
                 max_rhat: float | None = 1.01, min_ess: float | None = 1000.0,
                 log_likelihood: bool = True, coordinates="scale-free",
                 reseed_gap: float | None = RESEED_GAP, likelihood: str = "auto") -> JointPosteriorResult:
    """Sample the joint posterior of several records (shared theta, one eps each).

    Parameters
    ----------
    datasets : sequence of Dataset or path
        At least one record (``t, x, z``).
    model : {"present", "coupled", "bw"} or HysteresisModel
    labels : sequence of str, optional
        Names of the records (default: each dataset's name, else 1, 2, ...).
    priors, constraints
        As in :func:`bayes_bw.sampler.sample`; an ``"eps"`` prior applies to every record.
    estimate_options : mapping, optional
        Keyword arguments of :func:`bayes_bw.estimate.estimate` (per-record start).
    n_walkers : int, optional
        Default ``max(32, 2 ndim)`` rounded up to a multiple of 16.
    moves, seed, max_steps, check_every, n_tau, tau_rtol, max_rhat, min_ess
        As in :func:`bayes_bw.sampler.sample` (same stopping rule).
    log_likelihood : bool
        Store the pointwise log-likelihood (records concatenated) for LOO.
    coordinates : {"scale-free", "log", "paper"} or Coordinates
        Where the walkers move, as in :func:`bayes_bw.sampler.sample` (the
        scales are those of the first record; every ``eps_d`` in log).
    reseed_gap : float or None
        The pre-burn re-seeds walkers whose log-posterior stays more than this
        below the best walker's (default :data:`RESEED_GAP` = 20); None: no
        pre-burn, and all walkers start around the highest local maximum found.
    likelihood : {"auto", "conditional", "eiv"}
        Each record's likelihood by the rule of :func:`bayes_bw.sampler.sample` for that record alone
        (``"auto"``: errors-in-variables on a non-periodic record with noise on x, else conditional; the
        kinds can be mixed); ``"eiv"``: every record (an error where the filter does not support the
        settings, e.g. the coupled model). Stored per record (``likelihood_choices``).

    Returns
    -------
    JointPosteriorResult

    Notes
    -----
    Each record gets the input model of the two-stage estimator
    (:func:`bayes_bw.input_model.input_model`) and the default variance floor
    (:func:`bayes_bw.likelihood.default_sigma0`) at the noise level of its own
    two-stage estimate. A record under the errors-in-variables likelihood gets
    its filter as a single-record posterior does: the input prior and its q by
    maximum marginal likelihood at that record's two-stage estimate (its
    parameters where the estimate did not converge), the floor of x at the
    same noise level. The walkers start in a 1 % ball around the highest of
    several local maxima of the joint log-posterior (:func:`_start_centre`):
    found uphill from each per-record estimate, from the theta minimising
    ``sum_d E_z,d^2`` (bounded least squares started at the best estimate) and
    from that theta with m set to each of :data:`N_M_STARTS` values over the
    prior's m range, each ``eps_d`` at its moment estimate. The moves (the
    pilot runs after the pre-burn), stopping rule, burn-in and thinning are
    those of :func:`bayes_bw.sampler.sample`.

    Under a misfit the joint posterior has separate local modes (each a
    compromise theta with a different record's ``eps_d`` inflated; on the
    Table 5 records hundreds of log-units apart, see the README) that the
    ensemble moves rarely cross. So the walkers start spread over all the
    local maxima above (walker i at the i-th, cyclically), and a *pre-burn*
    (:func:`_pre_burn`: rounds of ``min(5 check_every, max_steps // 10)``
    steps, discarded; ``max_steps`` counts the chain only) re-seeds walkers
    left more than ``reseed_gap`` log-units below the best one. The message
    and ``pre_burn`` say how many moved and from how far below. The chain
    samples the highest mode found, not a mode proven global.

    Under a misfit, one record's ``eps_d`` can grow until the record is
    treated as noise (Eq. 15's relative weights favour the zero crossings of
    z): a joint ``eps_d`` far above the per-record eps is a misfit sign.

    Examples
    --------
    >>> from bayes_bw import load_dataset
    >>> from bayes_bw.joint import sample_joint
    >>> recs = [load_dataset(f"table5_{f}hz") for f in (3, 5, 7)]
    >>> res = sample_joint(recs, max_steps=300, max_rhat=None, min_ess=None)  # doctest: +SKIP
    >>> res.E_z()                                                              # doctest: +SKIP
    """
    t_start = time.perf_counter()
    model = get_model(model)
    data, labels = _records(datasets, labels)
    rule = StoppingRule.validated(max_steps=max_steps, check_every=check_every, n_tau=n_tau, tau_rtol=tau_rtol,
                                  max_rhat=max_rhat, min_ess=min_ess)
    seed = None if seed is None else as_int("seed", seed, minimum=0, maximum=MAX_SEED - 1)
    check_likelihood(likelihood)
    jl, ests, choices = _build_joint_log_posterior(data, model, labels, priors=priors, constraints=constraints,
                                                   estimate_options=estimate_options, likelihood=likelihood)
    n_walkers = _check_n_walkers(n_walkers, jl.ndim)
    check_moves(moves)
    ss_start, ss_emcee, ss_pre, ss_pilot = np.random.SeedSequence(seed).spawn(4)
    target = SampledTarget(jl, _joint_coordinates(jl, coordinates))
    rule = dataclasses.replace(rule, view=lambda c: target.from_sampling(c.reshape(-1, c.shape[-1])).reshape(c.shape))
    centres = _start_centres(jl, ests, target)
    if reseed_gap is None:  # without the pre-burn, walkers at a poor local maximum would stay there
        centres = centres[:1]
    pos = _start_ball(jl, centres, n_walkers, np.random.default_rng(ss_start))
    u0, pre, moves, pilot = _pre_burn_and_pilot(target, target.to_sampling(pos), moves, ss_pre, ss_pilot,
                                                steps=min(5 * rule.check_every, rule.max_steps // 10),
                                                gap=reseed_gap)
    sampler = seeded_ensemble(n_walkers, target, moves, ss_emcee)
    setup_s = time.perf_counter() - t_start - (pilot.wall_s if pilot is not None else 0.0)
    log = run_until_rule(sampler, emcee.State(u0), rule)
    log.wall_s += pilot.wall_s if pilot is not None else 0.0  # the pilot is part of the sampling
    kept = kept_draws(sampler)
    message = rule.message(log.done, kept.n_steps, kept.tau_all, late_walkers(kept.log_prob))
    if pre.sentence():
        message = f"{message}; {pre.sentence()}"
    kept = in_parameters(kept, target)
    if not log.done:
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
    return _joint_result(jl, data, ests, kept, log, message=message, seed=seed, setup_s=setup_s,
                         log_likelihood=log_likelihood, coordinates=target.coordinates, pre=pre, choices=choices,
                         moves=moves, pilot=pilot)


def _pre_burn_and_pilot(target, u: np.ndarray, moves, ss_pre, ss_pilot, *, steps: int, gap: float | None):
    """``(u0, pre-burn, chain moves, pilot or None)``: the pre-burn with the ensemble moves (or the given
    ones), then, for the default moves, the pilot from where it left the walkers (the highest mode)."""
    auto = moves is None or moves == "auto"
    moves = default_moves() if moves is None or isinstance(moves, str) else moves
    u0, pre = _pre_burn(target, u, moves, ss_pre, steps=steps, gap=gap)
    if not auto:
        return u0, pre, moves, None
    pilot = default_pilot(target, u0, ss_pilot)
    return pilot.positions, pre, pilot.moves(default_moves()), pilot


def _joint_coordinates(jl: JointLogPosterior, coordinates) -> Coordinates:
    """The sampling coordinates of the joint posterior (the first record's scales)."""
    if isinstance(coordinates, Coordinates):
        return coordinates
    if not isinstance(coordinates, str):
        raise TypeError(f"coordinates must be a name or a Coordinates, got {type(coordinates).__name__}")
    return default_coordinates(jl.prior, jl.components[0].data_scale, kind=coordinates, names=jl.names)


def _records(datasets, labels) -> tuple[list, list]:
    """The records as Datasets and their labels (names, else 1, 2, ...)."""
    if isinstance(datasets, (str, bytes)) or not isinstance(datasets, Sequence) or len(datasets) < 1:
        raise TypeError(f"datasets must be a non-empty sequence of Datasets or CSV paths, got {datasets!r}")
    data = [as_dataset(d) for d in datasets]
    if labels is None:
        labels = [_label(d, i) for i, d in enumerate(data)]
        if len(set(labels)) != len(labels):
            labels = [str(i + 1) for i in range(len(data))]
    return data, labels


def _build_joint_log_posterior(data: list, model, labels, *, priors, constraints, estimate_options,
                               likelihood: str = "conditional") -> tuple[JointLogPosterior, list, list]:
    """Per record: the estimator's input model, the two-stage estimate, the floor at its noise level and the
    likelihood (:func:`~bayes_bw.likelihood.selection.choose_likelihood`; the filter where it chooses ``"eiv"``)."""
    from .estimate import estimate
    from .input_model import input_model
    from .sampler import estimate_bounds

    comps, ests, choices = [], [], []
    for i, d in enumerate(data):
        exc = input_model(d)
        choice = choose_likelihood(likelihood, d, model, exc)
        lp = LogPosterior.from_data(d, model, priors=priors, constraints=constraints, excitation=exc)
        fit = {"bounds": estimate_bounds(lp.prior)} if lp.prior.scaled else {}
        est = estimate(d, model=model, excitation=exc, **{**fit, **dict(estimate_options or {})})
        ests.append(est)
        eps_ref = est.sigma if est.converged and est.sigma is not None and np.isfinite(est.sigma) else None
        lp = lp.with_sigma0(default_sigma0(d.z, eps_ref))
        if choice.name == "eiv":
            lp = EIVPosterior.build(lp, d, start=_filter_start(est, labels[i]), eps_ref=eps_ref)
        comps.append(lp)
        choices.append(choice)
    return JointLogPosterior(comps, labels=labels), ests, choices


def _filter_start(est, label: str):
    """Where a record's filter fits its q: the two-stage estimate, or its parameters if it did not converge."""
    if est.params is None:
        raise ValueError(f"record {label!r}: the errors-in-variables likelihood fits its q at the two-stage estimate, "
                         f"which failed ({est.message}); pass likelihood='conditional'")
    if est.converged:
        return est
    start = dict(est.params.to_dict())
    if est.sigma is not None and np.isfinite(est.sigma) and est.sigma > 0:
        start["eps"] = float(est.sigma)
    return start


def _check_n_walkers(n_walkers, ndim: int) -> int:
    if n_walkers is None:
        n_walkers = int(16 * math.ceil(max(32, 2 * ndim) / 16))
    n_walkers = as_int("n_walkers", n_walkers, minimum=1)
    if n_walkers < 2 * ndim:
        raise ValueError(f"n_walkers must be at least 2 * ndim = {2 * ndim}, got {n_walkers}")
    return n_walkers


def _with_noise_levels(jl: JointLogPosterior, theta: np.ndarray) -> np.ndarray | None:
    """``(theta, eps_1 .. eps_D)`` with each eps at its moment estimate at theta (None on a blow-up)."""
    eps = []
    for c, zs in zip(jl.components, jl.simulate(theta[None, :])):
        zs = zs[0]
        if not np.all(np.isfinite(zs)):
            return None
        e2 = float(np.sum((c.z - zs) ** 2 - c.sigma0**2) / np.sum(zs**2))
        lo, hi = c.prior.bounds["eps"].low, c.prior.bounds["eps"].high
        eps.append(float(np.clip(math.sqrt(max(e2, 1e-8)), lo * 1.01, hi * 0.99)))
    return np.r_[theta, eps]


#: Initial m of the joint start's multistart: this many values, geometric over the prior's m range up to 1.
N_M_STARTS = 6


def _start_centres(jl: JointLogPosterior, ests: list, target=None) -> list[np.ndarray]:
    """Starting points of the walkers: local maxima of the joint log-posterior, highest first.

    Candidates: every converged per-record estimate, their joint least-squares
    fit (:func:`_joint_least_squares`) and that fit with m replaced by each of
    :data:`N_M_STARTS` values over the prior's m range (a multistart over m,
    as the sensitivity study does for one record); each with every ``eps_d``
    at its moment estimate. With ``target`` (the sampled density), each
    candidate is moved uphill on it (:func:`_uphill`). Points that end within
    1e-6 (relative) of a higher one are dropped.
    """
    thetas = [e.params.to_array() for e in ests if e.converged and e.params is not None]
    if jl.n_records > 1 and thetas:
        ls = _joint_least_squares(jl, thetas)
        if ls is not None:
            thetas.append(ls)
            m_lo, m_hi = jl.prior.bounds["m"].low, jl.prior.bounds["m"].high
            for m0 in np.geomspace(max(m_lo, 1e-3), min(m_hi, 1.0), N_M_STARTS):
                th = ls.copy()
                th[list(jl.param_names).index("m")] = m0
                thetas.append(th)
    cands = [_with_noise_levels(jl, th) for th in thetas if th is not None]
    cands = [c for c in cands if c is not None and np.isfinite(jl(c))]
    if not cands:
        raise ValueError("no per-record two-stage estimate gives a finite joint log-posterior; the records may "
                         "not share a parameter set, or the priors exclude the estimates")
    if target is not None:
        cands = [_uphill(target, c) for c in cands]
    out: list[np.ndarray] = []
    for c in sorted(cands, key=lambda c: -float(np.ravel(jl(c))[0])):
        if not any(np.allclose(c, o, rtol=1e-6, atol=0) for o in out):
            out.append(c)
    return out


def _uphill(target, x0: np.ndarray, maxiter: int = 200) -> np.ndarray:
    """``x0`` (parameters) moved to a nearby local maximum of ``target`` (L-BFGS-B in the sampling coordinates).

    The gradient is by central differences, all 2 ndim points in one vectorised
    call; a side with a -inf log-density (a prior bound) is replaced by the
    one-sided difference. Returns ``x0`` when the search does not improve it.
    """
    from scipy.optimize import minimize

    u0 = target.to_sampling(x0[None, :])[0]
    n, h = u0.size, 1e-5
    steps = h * np.vstack([np.eye(n), -np.eye(n)])

    def cost(u):
        v = -target(np.vstack([u, u + steps]))
        if not np.isfinite(v[0]):
            return 1e300, np.zeros(n)
        fwd, bwd = (v[1:n + 1] - v[0]) / h, (v[0] - v[n + 1:]) / h
        g = np.where(np.isfinite(fwd) & np.isfinite(bwd), (fwd + bwd) / 2, np.where(np.isfinite(fwd), fwd, bwd))
        return float(v[0]), np.where(np.isfinite(g), g, 0.0)

    with np.errstate(all="ignore"):
        fit = minimize(cost, u0, jac=True, method="L-BFGS-B", options={"maxiter": maxiter})
    if not (np.all(np.isfinite(fit.x)) and fit.fun < cost(u0)[0]):
        return x0
    x = target.from_sampling(fit.x[None, :])[0]
    return x if np.all(np.isfinite(x)) else x0


def _start_ball(jl: JointLogPosterior, centres, n_walkers: int, rng: np.random.Generator) -> np.ndarray:
    """Walker i in a 1 % ball around ``centres[i % len(centres)]``, every one with a finite log-posterior."""
    centres = np.atleast_2d(np.asarray(centres, dtype=float))
    own = centres[np.arange(n_walkers) % centres.shape[0]]
    pos = np.full((n_walkers, jl.ndim), np.nan)
    for _ in range(200):
        todo = np.flatnonzero(np.isnan(pos[:, 0]))
        if not todo.size:
            return pos
        cand = own[todo] * (1 + 0.01 * rng.standard_normal((todo.size, jl.ndim)))
        ok = np.isfinite(jl(cand))
        pos[todo[ok]] = cand[ok]
    raise ValueError("could not place the walkers around the starting point (log-posterior -inf)")


def _joint_result(jl: JointLogPosterior, data: list, ests: list, kept: KeptDraws, log: RunLog, *, message: str,
                  seed, setup_s: float, log_likelihood: bool, coordinates: Coordinates,
                  pre: PreBurn, choices: list | None = None, moves=None, pilot=None) -> JointPosteriorResult:
    """The InferenceData (records concatenated) and the result."""
    n_walkers = kept.chain.shape[1]
    edges = np.r_[0, np.cumsum([c.n_samples for c in jl.components])]
    slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
    ll = None
    if log_likelihood:
        ll = np.concatenate(jl.log_likelihood_pointwise(kept.flat), axis=1).reshape(n_walkers, -1, int(edges[-1]))
    attrs = {"model": jl.model.name, "names": list(jl.names), "records": list(jl.labels), "burn": kept.burn,
             "thin": kept.thin, "n_steps": kept.n_steps, "n_walkers": n_walkers, "converged": log.done,
             "message": message, "seed": seed, "wall_s": log.wall_s, "setup_s": setup_s,
             "likelihood": "+".join(sorted({c.name for c in jl.components})),
             "likelihoods": [c.name for c in jl.components],
             "likelihood_choice": [c.to_dict() for c in choices or []],
             "eiv": {lab: {"q": c.filter.q, "q_info": c.filter.q_info, "sigma0_x": c.filter.sigma0_x}
                     for lab, c in zip(jl.labels, jl.components) if isinstance(c, EIVPosterior)},
             "coordinates": coordinates.to_dict(),
             "sampling_names": list(coordinates.names), "pre_burn": pre.to_dict(),
             "moves": [f"{type(m).__name__}:{w:g}" for m, w in moves_with_weights(moves or [])],
             "pilot": pilot.describe() if pilot is not None else None}
    idata = _arviz.build_inference_data(
        names=jl.names, draws=kept.draws, log_prob=kept.lp_draws, acceptance=np.full(kept.lp_draws.shape, np.nan),
        z_obs=np.concatenate([c.z for c in jl.components]), t=np.concatenate([d.t for d in data]),
        x=np.concatenate([d.x for d in data]), log_likelihood=ll, attrs=attrs,
    )
    return JointPosteriorResult(idata=idata, names=jl.names, log_posterior=jl, chain=kept.chain, tau=kept.tau,
                                burn=kept.burn, thin=kept.thin, n_steps=kept.n_steps, n_walkers=n_walkers,
                                converged=log.done, message=message, wall_s=log.wall_s, estimates=ests,
                                record_slices=slices, datasets=data, pre_burn=pre,
                                likelihood_choices=list(choices or []))
