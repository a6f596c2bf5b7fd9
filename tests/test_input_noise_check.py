"""The report's input-noise check: it flags a conditional posterior of a non-periodic record with noise on x.

The posterior of such a record converges with every other check passing while
it is many sd from the truth (19 sd in beta on a 2 % swept sine); the check must
fail there and pass where the conditional likelihood is adequate: a periodic
record (the Fourier input model averages the noise over the cycles), a
non-periodic record whose x is noise-free, or another likelihood.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from bayes_bw import CANONICAL_TRUTH, load_dataset, swept_sine, synthetic
from bayes_bw.diagnostics import (
    _input_noise_check,
    diagnose,  # noqa: F401 (the check is part of diagnose)
)
from bayes_bw.input_model import input_model


def _run(data, eps_mean, likelihood="conditional"):
    exc = input_model(data)
    return SimpleNamespace(data=data, x_model=exc.x, attrs={"input_model": dict(exc.info),
                                                            "likelihood": json.dumps({"name": likelihood})},
                           summary={"params": {"eps": {"mean": eps_mean}}})


SWEEP = swept_sine(1, 8, 20)


@pytest.mark.parametrize("name", ["swept_sine_table6", "rail_unevenness"])
def test_flags_the_bundled_non_periodic_records_with_noise_on_x(name):
    data = load_dataset(name)  # 2 % Eq. 15 noise on x and z; the conditional posterior's eps is 0.035-0.041
    d = _input_noise_check(_run(data, eps_mean=0.04))
    assert d is not None and not d.ok and "does not propagate" in d.message


def test_flags_a_sweep_with_noise_on_x_even_at_the_true_eps():
    data = synthetic("present", CANONICAL_TRUTH, SWEEP, noise=0.02, seed=0)
    d = _input_noise_check(_run(data, eps_mean=0.02))
    assert not d.ok
    assert "0.0196" in d.value  # the fourth-difference level of the 2 % noise on x


def test_passes_a_sweep_whose_x_is_noise_free():
    data = synthetic("present", CANONICAL_TRUTH, SWEEP, noise=0.02, seed=0, noise_on="z")
    d = _input_noise_check(_run(data, eps_mean=0.02))
    assert d.ok  # the fourth differences of the clean sweep leak ~3e-5, far below the floor


@pytest.mark.parametrize("name", ["harmonic_3hz_5pct", "table5_3hz", "harmonic_3hz_1pct"])
def test_passes_periodic_records_where_the_fourier_model_averages_the_noise(name):
    data = load_dataset(name)
    d = _input_noise_check(_run(data, eps_mean=data.truth["eps"]))
    assert d.ok and "Fourier" in d.message


def test_not_applied_to_another_likelihood():
    data = load_dataset("swept_sine_table6")
    assert _input_noise_check(_run(data, eps_mean=0.02, likelihood="eiv")) is None
