"""The compiled errors-in-variables filter (``filter_batch``) against stored values of the previous kernel.

``tests/data/eiv_kernel_reference.npz`` was written by
``benchmarks/eiv_kernel_reference.py`` with the one-row-per-thread kernel
(frozen in ``benchmarks/_eiv_kernels_v1.py``) on a fixed-seed nonlinear case:
a 2.5 s swept sine of the Section 3.4 truth with 2 % Eq. 15 noise, twelve
parameter rows spread over the prior box (small and large m and n, q from 30
to 3e4 so that many sigma points reverse inside an interval), one that blows
up and one with a NaN parameter; Eq. 6 and Eq. 2, cubature and Gauss--Hermite
rules, with and without an iterated update.

Tolerance: every finite stored row moves by less than 1e-10 relative when the
data are perturbed by 1e-15 (the generator checks it and stores the measured
sensitivity), so the rounding of a kernel that evaluates the same filter in
another order accounts for at most ~1e-10; 1e-9 relative leaves a factor 10
for that and still fails on a change of the filter itself. Measured with
mutated copies of the kernel, the smallest change to a finite row was 7.7e-8
relative (k2 in place of k3 in the RK4 combination), 1.5e-4 for dropping the
process noise carried into z_BW by the mean slope, 4e-3 for dropping the
split at a velocity reversal.
"""

from pathlib import Path

import numpy as np
import pytest

from bayes_bw.likelihood._eiv_kernels import filter_batch
from bayes_bw.likelihood.eiv import point_set
from bayes_bw.models._kernels import BOUC_WEN, PRESENT

REF = Path(__file__).resolve().parent / "data" / "eiv_kernel_reference.npz"
SETTINGS = {"present": (PRESENT, ("cubature", "cubature"), 0, True),
            "bw": (BOUC_WEN, ("cubature", "cubature"), 0, False),
            "gh": (PRESENT, ("gh3", "gh5"), 1, False)}
#: Rows of the stored per-sample terms (``PW_ROWS`` of the generator).
PW_ROWS = np.array([0, 6, 9, 10])


@pytest.fixture(scope="module")
def ref():
    with np.load(REF) as f:
        return {k: f[k] for k in f.files}


def _run(d, code, rules, iterations, pointwise, rows=slice(None)):
    xi_p, w_p = point_set(3, rules[0])
    xi_u, w_u = point_set(2, rules[1])
    z = d["zobs_bw"] if code == BOUC_WEN else d["zobs"]
    with np.errstate(all="ignore"):
        return filter_batch(code, np.ascontiguousarray(d["thetas"][rows]), np.ascontiguousarray(d["eps"][rows]),
                            np.ascontiguousarray(d["q"][rows]), d["F"], d["Q"], d["xobs"], z, float(d["dt"]),
                            d["mu0"], d["p0"], float(d["sx0"]), float(d["sz0"]), xi_p, w_p, xi_u, w_u, iterations,
                            pointwise)


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_filter_equals_the_stored_reference(ref, setting):
    code, rules, it, pw = SETTINGS[setting]
    total, ll = _run(ref, code, rules, it, pw)
    want = ref[f"{setting}_total"]
    assert np.all(ref[f"{setting}_sensitivity"][np.isfinite(want)] < 1e-10)
    np.testing.assert_array_equal(np.isfinite(total), np.isfinite(want))
    assert np.all(total[~np.isfinite(want)] == -np.inf)
    fin = np.isfinite(want)
    np.testing.assert_allclose(total[fin], want[fin], rtol=1e-9, atol=0)
    if pw:
        got, exp = ll[PW_ROWS], ref[f"{setting}_ll"]
        for j, r in enumerate(PW_ROWS):
            if not np.isfinite(want[r]):
                continue
            for col in range(5):
                scale = np.abs(exp[j, :, col]).max()
                np.testing.assert_allclose(got[j, :, col], exp[j, :, col], rtol=1e-9, atol=1e-9 * scale,
                                           err_msg=f"row {r}, column {col}")


def test_rows_of_a_block_are_independent(ref):
    """A row's value does not depend on which rows share its block, nor on the batch's size."""
    code, rules, it, _ = SETTINGS["present"]
    full = _run(ref, code, rules, it, False)[0]
    for rows in (slice(0, 1), slice(3, 4), slice(2, 9), slice(5, 12)):
        part = _run(ref, code, rules, it, False, rows)[0]
        np.testing.assert_array_equal(part, full[rows])
    big = {k: v for k, v in ref.items()}
    rep = np.arange(40) % 12
    for k in ("thetas", "eps", "q"):
        big[k] = ref[k][rep]
    np.testing.assert_array_equal(_run(big, code, rules, it, False)[0], full[rep])
