import numpy as np

from bayes_bw import CANONICAL_TRUTH, GeneralizedBoucWen, harmonic


def test_canonical_case_runs_and_is_bounded():
    sim = GeneralizedBoucWen().simulate(CANONICAL_TRUTH, harmonic(1.0, 3.0))
    assert sim.z.shape == (667,)
    assert sim.finite
    # |z_BW| <= (alpha / (beta + gamma))^(1/n) = 1 for this truth
    assert np.max(np.abs(sim.z_bw)) <= 1.0
