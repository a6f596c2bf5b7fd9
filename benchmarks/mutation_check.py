"""Mutation check: apply one deliberate bug at a time and see whether the relevant tests catch it.

Every mutation is a textual patch of one line of the package (``old`` must occur exactly once in
the file, so a mutation that no longer applies is reported, not silently skipped). For each:
copy ``bayes_bw/`` to a temporary directory, patch the copy, run the mutation's tests with that
copy first on ``PYTHONPATH`` and report

* ``killed``   -- the tests failed (the bug is caught),
* ``survived`` -- the tests passed (the bug would ship),
* ``error``    -- the tests could not run (e.g. import error): counted apart.

A baseline run of every listed test on the unpatched copy must pass first. The result is written
to ``benchmarks/results/mutation.json`` with the kill rate per module group.

Usage::

    python benchmarks/mutation_check.py                  # every mutation
    python benchmarks/mutation_check.py --only burn-1tau cov-x1.5
    python benchmarks/mutation_check.py --list

Run it from the repository root; it needs the test suite's dependencies only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "bayes_bw"
RESULT = ROOT / "benchmarks" / "results" / "mutation.json"


@dataclass
class Mutation:
    id: str
    file: str  # relative to bayes_bw/
    old: str
    new: str
    tests: tuple  # pytest node ids / files (relative to the repository root)
    what: str
    group: str  # sampler, estimator, likelihood, plots, results
    required: bool = False  # named in the audit that asked for this check


T = "tests/test_truths.py"
L = "tests/test_likelihood.py"
SAMPLER_T = "tests/test_sampler.py"
MUTATIONS = [
    # -- the six of the audit ------------------------------------------------------------------------------------
    Mutation("burn-1tau", "diagnostics.py", "math.ceil(2 * np.max(tau_all))", "math.ceil(1 * np.max(tau_all))",
             (f"{T}::test_burn_in_is_two_tau_and_thinning_half_the_kept_tau",
              f"{T}::test_the_sampler_burn_in_and_thinning_recomputed"),
             "burn-in of 1 tau instead of 2 tau", "sampler", True),
    Mutation("rule-min-tau", "diagnostics.py", "n > n_tau * np.max(tau_all)", "n > n_tau * np.min(tau_all)",
             (f"{T}::test_stopping_rule_uses_the_largest_tau",), "stopping rule on the smallest tau", "sampler",
             True),
    Mutation("summary-ignores-hdi", "_arviz.py", "hdi_prob=hdi_prob, kind=\"all\"", "hdi_prob=0.9, kind=\"all\"",
             (f"{T}::test_summary_hdi_at_a_non_default_level",), "summary ignores hdi_prob", "results", True),
    Mutation("cov-x1.5", "estimate/_lsq.py", "return s2 * inv / np.outer(d, d)",
             "return 1.5 * s2 * inv / np.outer(d, d)",
             (f"{T}::test_covariance_is_s2_inverse_normal_matrix_and_matches_monte_carlo",),
             "estimate covariance x 1.5", "estimator", True),
    Mutation("loop-band-50", "plots.py", "def loop_plot(result, *, prob: float = 0.9,",
             "def loop_plot(result, *, prob: float = 0.5,",
             (f"{T}::test_loop_plot_draws_the_90_percent_predictive_band",), "loop plot band at 50 %", "plots",
             True),
    Mutation("I1-sign", "estimate/equation_error.py", "cols.insert(0, G)", "cols.insert(0, -G)",
             (f"{T}::test_stage1_damping_regressor_is_the_closed_form",),
             "stage-1 regressor I1 with the wrong sign (present/coupled)", "estimator", True),
    # -- sampler ----------------------------------------------------------------------------------------------------
    Mutation("thin-tau", "diagnostics.py", "thin = max(1, int(np.max(tau) / 2))", "thin = max(1, int(np.max(tau)))",
             (f"{T}::test_burn_in_is_two_tau_and_thinning_half_the_kept_tau",), "thinning by tau instead of tau/2",
             "sampler"),
    Mutation("rule-unsettled", "diagnostics.py", "np.all(np.abs(tau_all - tau_prev) < tau_rtol * tau_all)",
             "np.all(np.abs(tau_all - tau_prev) < 1e9 * tau_all)", (f"{T}::test_stopping_rule_needs_tau_settled",),
             "stopping rule ignores whether tau settled", "sampler"),
    Mutation("rule-min-rhat", "diagnostics.py", "(max_rhat is None or np.max(rh) <= max_rhat)",
             "(max_rhat is None or np.min(rh) <= max_rhat)", (f"{T}::test_stopping_rule_needs_every_r_hat",),
             "R-hat condition on the best coordinate only", "sampler"),
    Mutation("rule-late-walker", "diagnostics.py", "if arr > n // 2:", "if arr > n:",
             (f"{T}::test_stopping_rule_needs_every_walker_in_the_bulk_by_half_way",),
             "late walkers allowed past half way", "sampler"),
    Mutation("acceptance-inverted", "diagnostics.py", "return np.any(chain != prev, axis=2)",
             "return np.all(chain == prev, axis=2)", (f"{SAMPLER_T}::test_inference_data_groups_and_shapes",),
             "per-draw acceptance counts the rejections", "sampler"),
    Mutation("check-skips", "diagnostics.py", "(iteration // self.check_every + 1) * self.check_every",
             "(iteration // self.check_every + 2) * self.check_every",
             (f"{SAMPLER_T}::test_interrupted_and_resumed_run_equals_uninterrupted",
              "tests/test_resume.py::test_resume_with_another_seed_records_the_first_seed_and_the_step",
              f"{T}::test_checks_fall_on_every_multiple_of_check_every"),
             "convergence checked every other interval", "sampler"),
    Mutation("global-rng-leak", "_run.py", "        np.random.set_state(saved)  # noqa: NPY002",
             "        pass", (f"{SAMPLER_T}::test_same_seed_same_chain_and_global_state_untouched",),
             "the caller's global numpy random state is not restored", "sampler"),
    Mutation("eps-start-squared", "likelihood/noise.py",
             "        eps = math.sqrt(max(float(np.sum(r2) / np.sum(zsim**2)), 1e-8))\n",
             "        eps = max(float(np.sum(r2) / np.sum(zsim**2)), 1e-8)\n",
             (f"{T}::test_noise_start_is_the_moment_estimate",), "start ball of eps at eps^2", "sampler"),
    # -- likelihood ------------------------------------------------------------------------------------------------
    Mutation("var-eps-not-squared", "likelihood/noise.py", "np.maximum((eps[:, None] * zsim) ** 2, self.sigma0**2)",
             "np.maximum(eps[:, None] * zsim**2, self.sigma0**2)",
             (f"{L}::test_log_posterior_matches_naive_implementation", f"{L}::test_predictive_noise_follows_eq15"),
             "noise variance eps z^2 instead of (eps z)^2", "likelihood"),
    Mutation("loglik-half-log", "likelihood/noise.py", "ll = -0.5 * (_LOG_2PI + np.log(v) + (z - zsim) ** 2 / v)",
             "ll = -0.5 * (_LOG_2PI + 0.5 * np.log(v) + (z - zsim) ** 2 / v)",
             (f"{L}::test_log_posterior_matches_naive_implementation",
              "tests/test_noise_models.py::test_compiled_log_likelihood_equals_the_numpy_sum"),
             "log-likelihood with half the log-variance term (pointwise, numpy)", "likelihood"),
    Mutation("kernel-loglik-half-log", "models/_kernels.py", "        acc += math.log(v) + r * r / v\n",
             "        acc += 0.5 * math.log(v) + r * r / v\n",
             (f"{L}::test_log_posterior_matches_naive_implementation",),
             "log-likelihood with half the log-variance term (the compiled one the sampler calls)", "likelihood"),
    Mutation("loguniform-sign", "likelihood/base.py", "val = -np.log(np.where(inside, x, 1.0))",
             "val = np.log(np.where(inside, x, 1.0))",
             (f"{L}::test_bounded_prior_is_a_normalised_density", f"{L}::test_prior_density_value"),
             "log-uniform prior density x instead of 1/x", "likelihood"),
    Mutation("floor-ignores-noise", "likelihood/noise.py", "return SIGMA0_NOISE_REL * float(eps_ref) * rms",
             "return SIGMA0_NOISE_REL * 0.05 * rms", (f"{T}::test_default_floor_scales_with_the_noise_level",),
             "variance floor not scaled by the noise level", "likelihood"),
    # -- estimator -----------------------------------------------------------------------------------------------
    Mutation("stage1-unscaled", "estimate/equation_error.py", "        coef = coef / scale\n",
             "        coef = coef * scale\n",
             ("tests/test_estimate.py::test_stage1_is_exact_up_to_quadrature_for_bouc_wen_at_the_true_n",),
             "stage-1 coefficients rescaled wrongly",
             "estimator"),
    Mutation("cov-dof", "estimate/_lsq.py", "s2 = float(r @ r) / (K - k)", "s2 = float(r @ r) / K",
             (f"{T}::test_covariance_is_s2_inverse_normal_matrix_and_matches_monte_carlo",),
             "residual variance without the k degrees of freedom", "estimator"),
    Mutation("Ez-squared", "data.py", "return math.sqrt(float(np.sum((zm - zp) ** 2)) / den)",
             "return float(np.sum((zm - zp) ** 2)) / den",
             ("tests/test_data.py::test_relative_error_Ez", "tests/test_data.py::test_Ez_of_eq15_noise"),
             "E_z (Eq. 16) without the square root", "estimator"),
]


def _run_tests(pkg_parent: Path, tests, timeout: float) -> tuple[str, float, str]:
    env = dict(os.environ, PYTHONPATH=str(pkg_parent), MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1")
    # run from the copy's folder: ``python -m`` puts the working directory first on sys.path, so running
    # from the repository would import the unpatched package; the configuration is the repository's
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-m", "not calibration",
           "-c", str(ROOT / "pyproject.toml"), "--rootdir", str(ROOT), *[str(ROOT / t) for t in tests]]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=pkg_parent, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "killed", time.perf_counter() - t0, "timeout"  # a mutation that hangs the tests is caught
    dt = time.perf_counter() - t0
    tail = (proc.stdout + proc.stderr).strip().splitlines()[-1:] or [""]
    status = {0: "survived", 1: "killed"}.get(proc.returncode, "error")
    return status, dt, tail[0]


def _copy_package(dest: Path) -> Path:
    target = dest / "bayes_bw"
    # keep __pycache__ (numba's cache of unchanged kernels is reused: same mtime and size)
    shutil.copytree(PACKAGE, target, copy_function=shutil.copy2)
    return target


def _check_import(pkg_parent: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(pkg_parent))
    out = subprocess.run([sys.executable, "-c", "import bayes_bw; print(bayes_bw.__file__)"], env=env,
                         capture_output=True, text=True, cwd=pkg_parent).stdout.strip()
    if not out.startswith(str(pkg_parent)):
        raise SystemExit(f"the copied package is not the one imported ({out}); check PYTHONPATH handling")


def apply(m: Mutation, pkg: Path) -> None:
    path = pkg / m.file
    text = path.read_text(encoding="utf-8")
    count = text.count(m.old)
    if count != 1:
        raise ValueError(f"mutation {m.id}: {m.old!r} occurs {count} times in {m.file} (expected once)")
    path.write_text(text.replace(m.old, m.new), encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", metavar="ID", help="run these mutations only")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per test run")
    ap.add_argument("--no-write", action="store_true", help="do not write benchmarks/results/mutation.json")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.id in args.only]
    if args.list:
        for m in chosen:
            print(f"{m.id:22s} {m.group:10s} {'*' if m.required else ' '} {m.what}")
        return 0
    rows = []
    with tempfile.TemporaryDirectory(prefix="bayes_bw_mut_") as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        _copy_package(base)
        _check_import(base)
        all_tests = sorted({t for m in chosen for t in m.tests})
        status, dt, tail = _run_tests(base, all_tests, args.timeout)
        print(f"baseline ({len(all_tests)} test targets): {status} in {dt:.0f} s -- {tail}", flush=True)
        if status != "survived":
            print("the unpatched package fails the tests: fix that first", file=sys.stderr)
            return 1
        for m in chosen:
            work = Path(tmp) / m.id
            work.mkdir()
            pkg = _copy_package(work)
            apply(m, pkg)
            status, dt, tail = _run_tests(work, m.tests, args.timeout)
            shutil.rmtree(work, ignore_errors=True)
            rows.append({**asdict(m), "tests": list(m.tests), "status": status, "seconds": round(dt, 1),
                         "last_line": tail})
            print(f"{m.id:22s} {status:9s} {dt:6.1f} s  {m.what}", flush=True)
    groups = {}
    for r in rows:
        g = groups.setdefault(r["group"], {"killed": 0, "survived": 0, "error": 0})
        g[r["status"]] += 1
    killed = sum(r["status"] == "killed" for r in rows)
    valid = sum(r["status"] != "error" for r in rows)
    summary = {
        "mutations": len(rows),
        "killed": killed,
        "survived": [r["id"] for r in rows if r["status"] == "survived"],
        "errors": [r["id"] for r in rows if r["status"] == "error"],
        "kill_rate": killed / valid if valid else None,
        "required_all_killed": all(r["status"] == "killed" for r in rows if r["required"]),
        "by_group": {g: {**v, "kill_rate": v["killed"] / max(v["killed"] + v["survived"], 1)}
                     for g, v in sorted(groups.items())},
    }
    print(json.dumps(summary, indent=2))
    if not args.no_write and not args.only:
        RESULT.parent.mkdir(parents=True, exist_ok=True)
        RESULT.write_text(json.dumps({"summary": summary, "mutations": rows}, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {RESULT.relative_to(ROOT)}")
    return 0 if not summary["survived"] and not summary["errors"] else 1


if __name__ == "__main__":
    sys.exit(main())
