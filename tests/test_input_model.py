"""The input model has one home, bayes_bw.input_model, and every caller gets the same one.

The truth of the choices (Fourier at a recorded or detected fundamental, spline for a sweep, a
measured velocity used as is) is the construction of each record; the identity of the callers'
input models is checked exactly (same info, bit-identical arrays).
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import bayes_bw
import bayes_bw.data
import bayes_bw.estimate
from bayes_bw import CANONICAL_TRUTH, Dataset, harmonic, swept_sine, synthetic
from bayes_bw import input_model as input_model_module
from bayes_bw.input_model import input_model
from bayes_bw.likelihood import LogPosterior

PACKAGE = Path(bayes_bw.__file__).parent


def _records():
    periodic = synthetic("present", CANONICAL_TRUTH, harmonic(1.0, 3.0), noise=0.02, seed=3)
    bare = Dataset(t=periodic.t, x=periodic.x, z=periodic.z)  # no sidecar: the fundamental is detected
    sweep = synthetic("present", CANONICAL_TRUTH, swept_sine(1.0, 5.0, duration=4.0), noise=0.01, seed=1)
    with_xdot = Dataset(t=periodic.t, x=periodic.x, z=periodic.z, xdot=harmonic(1.0, 3.0).xdot)
    return {"periodic": periodic, "bare": bare, "sweep": sweep, "with_xdot": with_xdot}


RECORDS = _records()


def _assert_same(a, b):
    assert a.info == b.info
    for name in ("x", "xdot", "xddot"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    ga, gb = a.integration_grid(), b.integration_grid()
    np.testing.assert_array_equal(ga.v_mid, gb.v_mid)


@pytest.mark.parametrize("name, method, fundamental, xdot", [
    ("periodic", "fourier", 3.0, None),          # the sidecar's fundamental
    ("bare", "fourier", pytest.approx(3.0, rel=1e-3), None),  # detected from x
    ("sweep", "spline", None, None),
    ("with_xdot", "fourier", pytest.approx(3.0, rel=1e-3), "measured"),
])
def test_the_choice_follows_the_record(name, method, fundamental, xdot):
    info = input_model(RECORDS[name]).info
    assert info["method"] == method
    assert info.get("fundamental") == fundamental
    assert info.get("xdot") == xdot
    if name == "with_xdot":
        np.testing.assert_array_equal(input_model(RECORDS[name]).xdot, harmonic(1.0, 3.0).xdot)


@pytest.mark.parametrize("name", sorted(RECORDS))
def test_every_caller_gets_the_same_input_model(name):
    data = RECORDS[name]
    ref = input_model(data)
    _assert_same(data.excitation(), ref)
    _assert_same(bayes_bw.estimate.input_model(data), ref)
    _assert_same(LogPosterior.from_data(data).excitation, ref)
    _assert_same(data.excitation(harmonics=4), input_model(data, harmonics=4))


def test_the_estimate_conditions_on_it():
    data = RECORDS["periodic"]
    _assert_same(bayes_bw.estimate.estimate(data, refine=False).excitation, input_model(data))


def test_moved_names_stay_importable_from_data():
    from bayes_bw.data import PERIODIC_R2, periodicity_check

    assert periodicity_check is input_model_module.periodicity_check
    assert PERIODIC_R2 == input_model_module.PERIODIC_R2
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        bayes_bw.data.nothing  # noqa: B018


def _module_level_imports(path: Path) -> set[str]:
    """The bayes_bw modules a file imports at import time (function bodies excluded)."""
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            out.add((node.module or "").split(".")[0] or ",".join(a.name for a in node.names))
    return out


def test_layering_around_the_input_model():
    # the input model sits below data (Dataset.excitation calls it) and reads records by duck typing;
    # tests/test_architecture.py checks the whole package's layering
    assert not _module_level_imports(PACKAGE / "input_model.py") & {"data", "datasets"}
    assert "input_model" not in _module_level_imports(PACKAGE / "excitation.py")
    above = {"estimate", "likelihood", "sampler", "report", "compare", "joint", "sensitivity", "cli"}
    assert not _module_level_imports(PACKAGE / "input_model.py") & above
