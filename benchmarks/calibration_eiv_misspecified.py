"""Can ``tests/test_calibration_eiv.py`` fail? Its errors-in-variables test with the noise level misspecified.

The first ``--records`` records of the test (default 10) are sampled with eps
fixed at half its true value (``OPTIONS["eiv"] = {"likelihood": "eiv",
"eps": EPS / 2}``) instead of sampled, through the same batch runner, and
the test's own assertion (:func:`assert_calibrated`, the family-wise band at
that R and rms z <= 1.3 on the asserted coordinates) is applied. The script
exits 0 when the assertion fails, as it must, and 1 when it passes. Measured
(10 records, 138 s of CPU at load 30-50): alpha rms z 1.91, n rms z 1.98 and
n 4 of 10 at 90 % (band [5, 10]); the assertion fails.

Usage::

    nice -n 10 python benchmarks/calibration_eiv_misspecified.py --records 10 --out /tmp/eiv_misspecified
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent / "tests"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=10)
    ap.add_argument("--out", type=Path, required=True, help="batch folder (resumable)")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(TESTS))
    import test_calibration_eiv as t
    from _coverage import collect

    from bayes_bw.batch import run_batch

    t.OPTIONS = {"eiv": {"likelihood": "eiv", "eps": t.EPS / 2}}
    recs = t.records("eiv")[: args.records]
    res = run_batch(recs, args.out, mode="sample", sample_options=t.RUN, workers=args.workers, plots=False,
                    report=False, posterior=False, batch_report=False, progress=False,
                    analyses={"coverage": {"levels": list(t.LEVELS)}})
    rows = {r["name"]: r for r in res.rows}
    rs = [rows[r.name] for r in recs]
    names = t.NAMES[:6]  # eps is fixed, not sampled
    hits, info = collect(rs, names)
    try:
        t.assert_calibrated(hits, t.rms_z(rs, names), info, f"EIV, eps fixed at EPS / 2, {len(rs)} records")
    except AssertionError as exc:
        print("the test fails, as it must:", str(exc).splitlines()[0])
        return 0
    print("the test PASSED: it did not detect the misspecified noise level")
    return 1


if __name__ == "__main__":
    sys.exit(main())
