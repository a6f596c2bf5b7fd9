"""Calibration of the errors-in-variables posterior on a non-periodic record with noise on x.

The setting: the present model with the Section 3.4 truth
(``CANONICAL_TRUTH``), a swept sine 1--8 Hz at 200 Hz (amplitude 1 at 1 Hz,
-30 dB/decade; ``swept_sine(1, 8, DURATION)``, default ``DURATION`` = 8 s,
1600 samples; ``benchmarks/bench_eiv.py`` uses 20 s, which cost about 500 s
per errors-in-variables posterior on the loaded machine with the ensemble
moves alone and 25 s of CPU (median) with the pilot's independence
proposals, ``--duration 20`` -- gamma's information sits in the first two cycles, which every
duration keeps) and Eq. 15 noise 2 % on x and z. Other settings: ``--noise``
(the Eq. 15 level on x and z, default 0.02) and ``--truth table6`` (the
Table 6 set of ``tests/test_calibration_table6.py``, c = 0.0055, m = 0.77,
alpha = 0.9614, beta = 1.1226, gamma = -0.6724, n = 2.8639, inside the default
prior box and the default constraint set "bounded"; default ``canonical``);
both are stored in each line's setting (``truth``, ``eps``), so settings
never mix, and the default setting is the one of the earlier lines. ``R`` records (noise seeds
``SEED0 + i``, sampler seed i) are each sampled twice from the sampler's
default start: with ``likelihood="eiv"`` (the filter,
:mod:`bayes_bw.likelihood.eiv`) and with ``likelihood="conditional"`` (the
negative control: the input model built from the noisy x taken as exact).
For every coordinate (c, m, alpha, beta, gamma, n, eps) the central 50 % and
90 % intervals (quantiles 0.25/0.75 and 0.05/0.95 of the kept draws) are
checked for the truth, and ``z = (posterior mean - truth) / posterior sd`` is
stored.

Acceptance (issue "An honest posterior when the input is measured with noise")
-------------------------------------------------------------------------------
1. Counts inside a family-wise binomial band, as in
   ``tests/test_calibration_table6.py``: for calibrated intervals one cell's
   count (coordinate x level) is Binomial(R, p), p = 0.5 or 0.9 (the records
   are independent). The 7 x 2 = 14 cells of one likelihood share a
   family-wise false-alarm rate ``ALPHA_FAMILY`` = 0.01: Bonferroni gives the
   per-cell two-sided level a = 0.01 / 14 = 7.14e-4 and the band
   ``[lo, hi]``, ``lo = binom.ppf(a / 2, R, p)``, ``hi = binom.isf(a / 2, R, p)``.
   At R = 40: [28, 40] for 90 % and [10, 30] for 50 %; at R = 30: [20, 30]
   and [6, 24]; at R = 20: [12, 20] and [3, 17] (``band`` recomputes them for
   whatever R was reached). Power of one cell at R = 40: a true 90 %-interval
   coverage of 70 % is flagged with probability 0.42, of 60 % with 0.87.
2. ``rms z <= 1.3`` per parameter. For an unbiased posterior whose sd is the
   sampling sd, z is about standard normal and rms z about
   sqrt(chi2_R / R): P(rms z > 1.3) = P(chi2_R > 1.69 R) is 0.41 % at R = 40
   (2.9 % over seven independent parameters), 1.05 % at R = 30 and 2.75 %
   at R = 20 (its 99.5 % quantile is 1.29, 1.34 and 1.41), so the issue's
   fixed threshold is a one-sided test whose false-alarm rate falls as R
   grows.
The negative control must fail the same test (some cell below its band, or
some rms z above 1.3).

Chain length: the relaxed stopping rule of ``tests/test_calibration_table6.py``
(``n_tau`` 30, bulk ESS >= 300, no R-hat condition, at most ``--max-steps``
steps; its docstring gives the argument: coverage needs unbiased intervals,
and the expected mass inside an empirical 90 % interval of 300 effective
draws is 0.894, far inside the band). Runs that stop at ``--max-steps`` are
kept (dropping them would select on the data) and flagged.

One JSON line per record and likelihood is appended to ``--out`` (default
``benchmarks/results/coverage_eiv.jsonl``): the intervals, mean, sd, hits,
z, steps, converged, ESS, R-hat, wall and CPU time of the sampling call
(estimate, filter maximum and q fit included), the pilot of the default
moves (``pilot``: its k_hat, ESS fraction and whether the independence
proposals were used), the load average. Runs
already in the file (same setting, seed and likelihood) are skipped, so an
interrupted study resumes where it stopped. ``--summary`` prints, for every
setting in the file, the counts against the band and the rms z of its
records (and writes nothing).  Records run in ``--workers`` processes (one
numba thread each).

Results files: ``coverage_eiv.jsonl`` (default; phase resonator) and
``coverage_eiv_amfm.jsonl`` (tag ``amfm``) were measured with emcee 3.1.6's
DE snooker move and the ensemble moves alone; the runs with the corrected
snooker and the default pilot-and-independence moves are in
``coverage_eiv_pilot.jsonl`` (tag ``amfm``: same likelihood), a file of
their own so that the two samplers' lines never mix.

Usage::

    nice -n 5 python benchmarks/coverage_eiv.py --reps 40 --workers 2
    nice -n 10 python benchmarks/coverage_eiv.py --tag amfm --likelihoods eiv \
        --out benchmarks/results/coverage_eiv_amfm.jsonl      # the AM-FM resonator (docs/eiv.md)
    python benchmarks/coverage_eiv.py --summary
    python benchmarks/coverage_eiv.py --reps 1 --workers 1 --out /tmp/one.jsonl   # cost of one record
    nice -n 10 python benchmarks/coverage_eiv.py --tag amfm --workers 1 --noise 0.05 --truth table6 \
        --out benchmarks/results/coverage_eiv_pilot.jsonl   # one setting with today's sampler
    python benchmarks/coverage_eiv.py --summary --out benchmarks/results/coverage_eiv_pilot.jsonl
    nice -n 10 python benchmarks/coverage_eiv.py --tag amfm --workers 1 --excitation rail --seed0 13000 \
        --out benchmarks/results/coverage_eiv_rail.jsonl       # the rail profile (RAIL), 2 %
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from scipy.stats import binom

NAMES = ("c", "m", "alpha", "beta", "gamma", "n", "eps")
LEVELS = (0.5, 0.9)
LIKELIHOODS = ("eiv", "conditional")
EPS = 0.02
SEED0 = 11000
DURATION = 8.0
ALPHA_FAMILY = 0.01
RMS_Z_MAX = 1.3
RUN = dict(n_walkers=32, check_every=100, n_tau=30.0, tau_rtol=0.05, max_rhat=None, min_ess=300.0,
           progress=False, log_likelihood=False)
RESULTS = Path(__file__).resolve().parent / "results" / "coverage_eiv.jsonl"
#: The Table 6 set (``tests/test_calibration_table6.py``'s ``TABLE6``).
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)
#: ``--truth`` -> the name stored in the setting.
TRUTHS = {"canonical": "CANONICAL_TRUTH", "table6": "TABLE6"}


def truth_params(name: str) -> dict:
    """The parameter set stored under ``name`` in a setting (``"CANONICAL_TRUTH"`` or ``"TABLE6"``)."""
    if name == "TABLE6":
        return dict(TABLE6)
    if name == "CANONICAL_TRUTH":
        from bayes_bw import CANONICAL_TRUTH

        return dict(CANONICAL_TRUTH)
    raise ValueError(f"truth: expected one of {sorted(TRUTHS.values())}, got {name!r}")


def band(n_rep: int, p: float, alpha_cell: float) -> tuple[int, int]:
    """Acceptance band ``[lo, hi]`` of a Binomial(n_rep, p) count at two-sided level ``alpha_cell``."""
    return int(binom.ppf(alpha_cell / 2, n_rep, p)), int(binom.isf(alpha_cell / 2, n_rep, p))


#: ``--excitation rail``: the profile of the bundled ``rail_unevenness`` record and of docs/eiv.md's rail study
#: (20 s at 200 Hz, 0.5-10 Hz, rms 0.5, -30 dB/decade, profile seed 11), the same for every record.
RAIL = ["rail_unevenness", 20.0, 200.0, [0.5, 10.0], 0.5, -30.0, 11]


def excitation_of(spec: list):
    """The excitation stored in a setting: ``["swept_sine", f0, f1, duration, fs]`` or :data:`RAIL`'s form."""
    from bayes_bw import rail_unevenness, swept_sine

    if spec[0] == "swept_sine":
        return swept_sine(*spec[1:])
    if spec[0] == "rail_unevenness":
        duration, fs, band_hz, rms, slope, seed = spec[1:]
        return rail_unevenness(duration=duration, fs=fs, band=tuple(band_hz), rms=rms, slope_db_per_decade=slope,
                               seed=seed)
    raise ValueError(f"excitation: expected 'swept_sine' or 'rail_unevenness', got {spec[0]!r}")


def setting(args) -> dict:
    exc = ["swept_sine", 1.0, 8.0, args.duration, 200.0] if args.excitation == "sweep" else list(RAIL)
    out = {"truth": TRUTHS[args.truth], "excitation": exc, "eps": args.noise, "max_steps": args.max_steps,
           "run": RUN}
    if args.tag:  # a new version of the likelihood: its runs are kept apart from the earlier ones
        out["tag"] = args.tag
    if args.forcing != "auto":
        out["forcing"] = args.forcing
    return out


def one(i: int, seed0: int, duration: float, max_steps: int, likelihood: str, truth: str = "CANONICAL_TRUTH",
        noise: float = EPS, excitation: list | None = None, forcing: str = "auto") -> dict:
    """Sample record i under one likelihood (runs in a worker process).

    ``forcing`` other than ``"auto"``: the errors-in-variables filter is built with that forcing (the
    sampler has no argument for it; the filter class that ``EIVPosterior.build`` calls is replaced, in
    this worker process, by a subclass whose default forcing is that one).
    """
    import warnings

    if forcing != "auto":
        from bayes_bw.likelihood import eiv_target
        from bayes_bw.likelihood.eiv import EIVLikelihood

        class Forced(EIVLikelihood):
            def __init__(self, *a, **kw):
                kw.setdefault("forcing", forcing)
                super().__init__(*a, **kw)

        eiv_target.EIVLikelihood = Forced

    from bayes_bw import _arviz, synthetic
    from bayes_bw.exceptions import ConvergenceWarning
    from bayes_bw.sampler import sample

    params = truth_params(truth)
    exc = excitation_of(excitation or ["swept_sine", 1.0, 8.0, duration, 200.0])
    data = synthetic("present", params, exc, noise=noise, seed=seed0 + i)
    true = np.array([params[k] for k in NAMES[:6]] + [noise])
    w0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = sample(data, seed=i, max_steps=max_steps, likelihood=likelihood, **RUN)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    assert tuple(res.names) == NAMES, res.names
    flat = res.flat_samples()
    qs = np.quantile(flat, [0.05, 0.25, 0.75, 0.95], axis=0)
    mean, sd = flat.mean(axis=0), flat.std(axis=0)
    summ = res.summary()
    attrs = _arviz.attrs(res.idata)
    eiv = attrs.get("eiv") or {}
    choice = (eiv.get("q_info") or {}).get("prior_choice") or {}
    return {
        "i": i, "seed": seed0 + i, "likelihood": likelihood, "used": str(res.likelihood),
        "q": eiv.get("q"), "input_prior": [choice.get(k) for k in ("input_prior", "frequency")],
        "forcing": [choice.get(k) for k in ("forcing", "corner")],
        "pilot": attrs.get("pilot"),
        "truth": dict(zip(NAMES, true.tolist())),
        "interval50": {k: [float(qs[1, j]), float(qs[2, j])] for j, k in enumerate(NAMES)},
        "interval90": {k: [float(qs[0, j]), float(qs[3, j])] for j, k in enumerate(NAMES)},
        "hit50": {k: bool(qs[1, j] <= true[j] <= qs[2, j]) for j, k in enumerate(NAMES)},
        "hit90": {k: bool(qs[0, j] <= true[j] <= qs[3, j]) for j, k in enumerate(NAMES)},
        "mean": dict(zip(NAMES, mean.tolist())), "sd": dict(zip(NAMES, sd.tolist())),
        "z": {k: float((mean[j] - true[j]) / sd[j]) for j, k in enumerate(NAMES)},
        "steps": int(res.n_steps), "converged": bool(res.converged), "n_draws": int(flat.shape[0]),
        "ess_bulk_min": float(summ["ess_bulk"].min()), "r_hat_max": float(summ["r_hat"].max()),
        "wall_s": wall, "cpu_s": cpu, "load": list(os.getloadavg()), "pid": os.getpid(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def read_rows(path: Path, want: dict | None = None) -> list[dict]:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            if want is None or r.get("setting") == want:
                rows.append(r)
    return rows


def summarize(rows: list[dict]) -> dict:
    """Counts against the family-wise band and rms z, per likelihood (records present under both only)."""
    by = {lk: {r["i"]: r for r in rows if r["likelihood"] == lk} for lk in LIKELIHOODS}
    common = sorted(set(by["eiv"]) & set(by["conditional"]) if by["conditional"] else set(by["eiv"]))
    a = ALPHA_FAMILY / (len(NAMES) * len(LEVELS))
    out = {"R": len(common), "records": common, "alpha_cell": a}
    if not common:
        return out
    for lk in LIKELIHOODS:
        if not by[lk]:
            continue
        rs = [by[lk][i] for i in common]
        cell, ok = {}, True
        for level in LEVELS:
            lo, hi = band(len(rs), level, a)
            counts = {k: sum(r[f"hit{int(level * 100)}"][k] for r in rs) for k in NAMES}
            inside = {k: bool(lo <= v <= hi) for k, v in counts.items()}
            ok &= all(inside.values())
            cell[f"{int(level * 100)}"] = {"band": [lo, hi], "counts": counts, "inside": inside}
        rmsz = {k: float(np.sqrt(np.mean([r["z"][k] ** 2 for r in rs]))) for k in NAMES}
        meanz = {k: float(np.mean([r["z"][k] for r in rs])) for k in NAMES}
        pilots = [r.get("pilot") for r in rs]
        rms_ok = all(v <= RMS_Z_MAX for v in rmsz.values())
        out[lk] = {"cells": cell, "counts_inside": bool(ok), "rms_z": rmsz, "rms_z_ok": bool(rms_ok),
                   "mean_z": meanz, "independence": sum(bool(p and p.get("independence")) for p in pilots),
                   "no_pilot": sum(p is None for p in pilots),
                   "passes": bool(ok and rms_ok), "converged": sum(r["converged"] for r in rs),
                   "steps": [r["steps"] for r in rs], "wall_s_median": float(np.median([r["wall_s"] for r in rs])),
                   "cpu_s_median": float(np.median([r["cpu_s"] for r in rs])),
                   "ess_min": float(min(r["ess_bulk_min"] for r in rs)),
                   "r_hat_max": float(max(r["r_hat_max"] for r in rs)),
                   "cpu_s_range": [float(min(r["cpu_s"] for r in rs)), float(max(r["cpu_s"] for r in rs))],
                   "wall_s_range": [float(min(r["wall_s"] for r in rs)), float(max(r["wall_s"] for r in rs))],
                   "load": [float(min(r["load"][0] for r in rs)), float(max(r["load"][0] for r in rs))],
                   "dates": [min(r["date"] for r in rs), max(r["date"] for r in rs)],
                   "not_converged": [r["i"] for r in rs if not r["converged"]]}
    return out


def print_summary(s: dict) -> None:
    both = "conditional" in s and "eiv" in s
    print(f"R = {s['R']} records{' with both likelihoods' if both else ''}, per-cell alpha {s['alpha_cell']:.3g}")
    for lk in LIKELIHOODS:
        if lk not in s:
            continue
        d = s[lk]
        print(f"{lk}: {d['converged']}/{s['R']} met the relaxed rule (not: {d['not_converged']}), "
              f"steps {min(d['steps'])}-{max(d['steps'])}, median wall {d['wall_s_median']:.0f} s "
              f"({d['wall_s_range'][0]:.0f}-{d['wall_s_range'][1]:.0f}), CPU {d['cpu_s_median']:.1f} s "
              f"({d['cpu_s_range'][0]:.1f}-{d['cpu_s_range'][1]:.1f}), min ESS {d['ess_min']:.0f}, "
              f"max R-hat {d['r_hat_max']:.3f}")
        print(f"  independence move on {d['independence']}/{s['R']} (no pilot recorded: {d['no_pilot']}); "
              f"{d['dates'][0]} - {d['dates'][1]}, load(1 min) {d['load'][0]:.1f}-{d['load'][1]:.1f}")
        for lev, c in d["cells"].items():
            print(f"  {lev} %: band {c['band']}  " + " ".join(
                f"{k}={v}{'' if c['inside'][k] else '*'}" for k, v in c["counts"].items()))
        print("  rms z: " + " ".join(f"{k}={v:.2f}{'' if v <= RMS_Z_MAX else '*'}" for k, v in d["rms_z"].items()))
        print("  mean z: " + " ".join(f"{k}={v:+.2f}" for k, v in d["mean_z"].items()))
        print(f"  counts inside: {d['counts_inside']}, rms z <= {RMS_Z_MAX}: {d['rms_z_ok']} -> passes: {d['passes']}")


def markdown(s: dict) -> str:
    """The summary as the table of ``docs/eiv.md`` (bold: outside the band or above the rms-z bound)."""
    head = "| likelihood | | band | " + " | ".join(NAMES) + " |"
    lines = [head, "|" + "---|" * (3 + len(NAMES))]
    for lk, label in (("eiv", "EIV"), ("conditional", "conditional")):
        if lk not in s:
            continue
        d = s[lk]
        for lev in ("90", "50"):
            c = d["cells"][lev]
            cells = [str(v) if c["inside"][k] else f"**{v}**" for k, v in c["counts"].items()]
            lines.append(f"| {label} | {lev} % | [{c['band'][0]}, {c['band'][1]}] | " + " | ".join(cells) + " |")
        cells = [f"{v:.2f}" if v <= RMS_Z_MAX else f"**{v:.2f}**" for v in d["rms_z"].values()]
        lines.append(f"| {label} | rms z | ≤ {RMS_Z_MAX} | " + " | ".join(cells) + " |")
        lines.append(f"| {label} | mean z | | " + " | ".join(f"{v:+.2f}".replace("-", "−")
                                                            for v in d["mean_z"].values()) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--first", type=int, default=0, help="first record index")
    ap.add_argument("--max-steps", type=int, default=3000)
    ap.add_argument("--duration", type=float, default=DURATION, help="of the sweep (s)")
    ap.add_argument("--excitation", choices=["sweep", "rail"], default="sweep",
                    help="the swept sine (default) or the rail profile of RAIL (its duration is its own)")
    ap.add_argument("--noise", type=float, default=EPS, help="Eq. 15 noise level on x and z (default %(default)s)")
    ap.add_argument("--truth", choices=sorted(TRUTHS), default="canonical",
                    help="the true parameters: the Section 3.4 set (default) or the Table 6 set")
    ap.add_argument("--seed0", type=int, default=SEED0, help="record i has noise seed SEED0 + i")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--likelihoods", default=",".join(LIKELIHOODS))
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--tag", default="", help="a name for the likelihood's version, stored in the setting "
                    "(runs of another tag are not mixed in); 'amfm': the AM-FM resonator among the input priors")
    ap.add_argument("--forcing", choices=["auto", "lowpass2"], default="auto",
                    help="the filter's forcing (default: the filter's own choice); stored in the setting")
    ap.add_argument("--markdown", action="store_true", help="with --summary: also print each setting's table")
    ap.add_argument("--summary", action="store_true",
                    help="print the summary of every setting in --out and exit (0 if the EIV posterior passes on all)")
    ap.add_argument("--control-from", type=Path, default=None,
                    help="with --summary: take the conditional control of a setting run with --likelihoods eiv "
                    "from this file (its runs of the same setting under any tag: the conditional likelihood does "
                    "not depend on the filter's input prior)")
    args = ap.parse_args(argv)
    if not (0.0 < args.noise < 1.0):
        ap.error(f"--noise: expected a level in (0, 1), got {args.noise}")
    want = setting(args) | {"seed0": args.seed0}
    if args.summary:
        settings = []
        for r in read_rows(args.out):
            if r.get("setting") not in settings:
                settings.append(r.get("setting"))
        passes = bool(settings)
        for st in settings:
            tag = f", tag {st['tag']}" if st.get("tag") else ""
            print(f"== truth {st['truth']}, {st['excitation']}, eps {st['eps']}, seed0 {st.get('seed0')}, "
                  f"max_steps {st['max_steps']}{tag}")
            rows = read_rows(args.out, st)
            if args.control_from is not None and not any(r["likelihood"] == "conditional" for r in rows):
                bare = {k: v for k, v in st.items() if k != "tag"}
                rows += [r for r in read_rows(args.control_from) if r["likelihood"] == "conditional"
                         and {k: v for k, v in r.get("setting", {}).items() if k != "tag"} == bare]
            s = summarize(rows)
            print_summary(s)
            if args.markdown and s["R"]:
                print(markdown(s))
            passes &= bool(s.get("eiv", {}).get("passes"))
        return 0 if passes else 1
    done = {(r["i"], r["likelihood"]) for r in read_rows(args.out, want)}
    # records in order, EIV first within a record: a stopped study holds complete pairs
    todo = [(i, lk) for i in range(args.first, args.first + args.reps) for lk in args.likelihoods.split(",")
            if (i, lk) not in done]
    print(f"{len(done)} runs in {args.out}, {len(todo)} to do; load {os.getloadavg()}", flush=True)
    os.environ["NUMBA_NUM_THREADS"] = "1"  # one thread per worker process
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futs = {pool.submit(one, i, args.seed0, args.duration, args.max_steps, lk, want["truth"], args.noise,
                            want["excitation"], args.forcing): (i, lk)
                for i, lk in todo}
        for f in as_completed(futs):
            i, lk = futs[f]
            try:
                row = f.result()
            except Exception as exc:  # keep the study going; the failure is recorded
                row = {"i": i, "likelihood": lk, "failed": f"{type(exc).__name__}: {exc}"}
                print(f"record {i} {lk}: FAILED {row['failed']}", flush=True)
                continue
            row["setting"] = want
            with open(args.out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            pilot = row.get("pilot") or {}
            print(f"record {i:2d} {lk:11s}: {row['steps']} steps, conv {row['converged']}, "
                  f"indep {pilot.get('independence')}, "
                  f"ESS {row['ess_bulk_min']:.0f}, {row['wall_s']:.0f} s wall, {row['cpu_s']:.0f} s CPU, "
                  f"90 % {''.join('x' if row['hit90'][k] else '.' for k in NAMES)}, "
                  "z " + " ".join(f"{row['z'][k]:+.1f}" for k in NAMES), flush=True)
    print_summary(summarize(read_rows(args.out, want)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
