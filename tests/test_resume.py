"""The HDF5 backend refuses files it did not write; a resumed run keeps its first seed and says where it
resumed; one tau per run; an honest progress bar; one "interrupted" line.

Short chains from the truth (100-200 steps): the tests are about bookkeeping, not convergence.
"""

from __future__ import annotations

import re
import warnings

import h5py
import numpy as np
import pytest

from bayes_bw import CANONICAL_TRUTH, harmonic, synthetic
from bayes_bw.cli import main
from bayes_bw.diagnostics import integrated_time
from bayes_bw.exceptions import ConvergenceWarning
from bayes_bw.report import load_run
from bayes_bw.sampler import sample

QUICK = dict(start=CANONICAL_TRUTH, check_every=100, progress=False, log_likelihood=False)


@pytest.fixture(scope="module")
def data():
    return synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.05, seed=11, name="resume")


def _walked(res, chain):
    """``chain`` (in the paper's parameters) in the coordinates the walkers moved in, where tau is measured."""
    from bayes_bw.sampler import _coordinates_of

    coords = _coordinates_of(res.log_posterior, "scale-free")
    return coords.to_sampling(chain.reshape(-1, chain.shape[-1])).reshape(chain.shape)


def _run(data, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return sample(data, **{**QUICK, **kw})


@pytest.fixture(scope="module")
def chain_file(data, tmp_path_factory):
    """A backend holding 100 steps of seed 1."""
    path = tmp_path_factory.mktemp("backend") / "chain.h5"
    _run(data, seed=1, max_steps=100, backend=path)
    return path


# -- item 6: files that are not a bayes_bw chain --------------------------------------------------------------
def test_corrupt_truncated_and_foreign_files_are_refused_untouched(data, chain_file, tmp_path):
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not hdf5 at all\n" * 100)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(chain_file.read_bytes()[: chain_file.stat().st_size // 2])
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("measurements", data=np.arange(10.0))
    empty = tmp_path / "empty.h5"
    empty.touch()
    cases = [(garbage, "is not an HDF5 file"), (truncated, "is corrupt or truncated"),
             (foreign, "is an HDF5 file of something else .*measurements"), (empty, "is an empty file")]
    for path, match in cases:
        before = path.read_bytes()
        with pytest.raises(ValueError, match=f"backend '{re.escape(str(path))}' {match}.*delete it or choose"):
            _run(data, seed=1, max_steps=100, backend=path)
        assert path.read_bytes() == before  # no bayes_bw group added, nothing rewritten


def test_cli_corrupt_backend_is_one_line(data, tmp_path, capsys):
    csv = data.to_csv(tmp_path / "d.csv")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)  # the HDF5 signature, then nothing
    rc = main(["sample", str(csv), "-o", str(tmp_path / "run"), "--backend", str(bad), "--no-progress"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"bayes-bw sample: error: backend {str(bad)!r} is corrupt or truncated")


# -- item 11: the seed of a resumed chain, and where it resumed ------------------------------------------------
def test_resume_with_another_seed_records_the_first_seed_and_the_step(data, chain_file, tmp_path):
    path = tmp_path / "chain.h5"
    path.write_bytes(chain_file.read_bytes())
    with pytest.warns(UserWarning, match="started with seed=1; .*records seed=1 \\(seed=7 is not used\\)"):
        res = _run(data, seed=7, max_steps=200, backend=path)
    straight = _run(data, seed=1, max_steps=200)
    assert res.resumed and res.resumed_from == 100 and res.seed == 1
    np.testing.assert_array_equal(res.chain, straight.chain)  # the chain is seed 1's ...
    assert res.summary_dict()["seed"] == 1 and res.summary_dict()["resumed_from"] == 100  # ... and says so
    assert res.idata.posterior.attrs["seed"] == 1
    # the tau history covers the whole chain, the first run's check included
    assert [it for it, _ in res.tau_history] == [100, 200]
    np.testing.assert_allclose(res.tau_history[0][1], integrated_time(_walked(straight, straight.chain[:100])),
                               rtol=1e-10)


def test_cli_says_it_resumed_and_prints_interrupted_once(data, tmp_path, capsys, monkeypatch):
    csv = data.to_csv(tmp_path / "d.csv")
    b = tmp_path / "b.h5"
    args = ["sample", str(csv), "-o", str(tmp_path / "run"), "--backend", str(b), "--no-progress", "--no-plots"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # 100 and 200 steps do not meet the stopping rule: exit status 3, files written
        assert main(args + ["--max-steps", "100"]) == 3
        capsys.readouterr()
        assert main(args + ["--max-steps", "200", "--seed", "0"]) == 3
    assert f"resumed the chain in {b} at step 100 (seed 0 of its first run)" in capsys.readouterr().out
    from bayes_bw.report.context import _run as run_section

    rows = {r["key"]: r["value"] for r in run_section(load_run(tmp_path / "run"))}
    assert rows["resumed"].startswith("from step 100 ") and rows["seed"] == "0"

    import bayes_bw.sampler

    def ctrl_c(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(bayes_bw.sampler, "run_until_rule", ctrl_c)
    assert main(args + ["--max-steps", "300"]) == 130
    out, err = capsys.readouterr()
    assert err.splitlines() == [f"bayes-bw sample: interrupted; every completed step is in {b}; run the same "
                                "command again to resume"]


# -- item 13: one tau ---------------------------------------------------------------------------------------------
def test_one_tau_everywhere(data, tmp_path):
    """The run's tau is the whole chain's: what the last check computed, the message, the summary, the files."""
    res = _run(data, seed=3, max_steps=200)
    # emcee's estimator on every step, in the coordinates the walkers moved in: the definition
    truth = integrated_time(_walked(res, res.chain))
    np.testing.assert_allclose(res.tau, truth, rtol=1e-12)
    last_it, last_tau = res.tau_history[-1]
    assert last_it == res.n_steps == 200
    np.testing.assert_allclose(last_tau, truth, rtol=1e-12)
    assert f"(tau = {np.max(truth):.1f})" in res.message
    summ = res.summary_dict()
    assert summ["tau"] == pytest.approx(np.max(truth), rel=1e-12)
    res.save(tmp_path / "run", plots=False)
    run = load_run(tmp_path / "run")
    np.testing.assert_allclose(run.attrs["tau"], truth, rtol=1e-12)
    np.testing.assert_allclose([run.summary["params"][n]["tau"] for n in res.names], truth, rtol=1e-12)
    # the thinning's tau (kept part) is another estimate, recorded apart
    kept = integrated_time(_walked(res, res.chain[res.burn:]))
    np.testing.assert_allclose(run.attrs["tau_kept"], kept, rtol=1e-12)
    assert res.thin == max(1, int(np.max(kept) / 2))


# -- item 15: the progress bar ----------------------------------------------------------------------------------
def _final_bar(err: str) -> str:
    return [seg for seg in re.split(r"[\r\n]", err) if seg.strip()][-1]


def test_progress_bar_of_a_converged_run_ends_at_its_length_without_a_percentage(data, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sample(data, start=CANONICAL_TRUTH, seed=4, max_steps=5000, check_every=50, n_tau=3, tau_rtol=10.0,
                     max_rhat=None, min_ess=None, progress=True, log_likelihood=False)
    assert res.converged and res.n_steps < 5000
    final = _final_bar(capsys.readouterr().err)
    assert final.startswith("sampling (at most 5000 steps): ")
    assert f" {res.n_steps}step " in final and "%" not in final and "converged" in final, final
    assert f"tau={np.max(res.tau):.1f}" in final and f"{res.n_steps / np.max(res.tau):.0f}/3 tau" in final


def test_progress_bar_of_a_capped_run_says_so(data, capsys):
    res = _run(data, seed=4, max_steps=200, progress=True)
    final = _final_bar(capsys.readouterr().err)
    assert " 200step " in final and "%" not in final and "max_steps reached" in final, final
    assert not res.converged
