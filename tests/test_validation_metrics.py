"""The wall-pressure noise measure of validation case 9 (validation/cases/wall_noise.py) on
synthetic records whose residual is known: a step-to-step alternation of amplitude a about a
constant level, sampled every 0.1 ms, so that the centred 2 ms moving mean (21 samples) of
the alternation is (-1)^k a / 21 and the residual is (-1)^k a (1 - 1/21); then one burst."""
import math

import numpy as np
import pytest


def _record(a, burst=0.0):
    from validation.cases.wall_noise import RGH, WINDOW
    t = np.arange(0.0, 1.0, 1e-4)
    p = 0.9 * RGH + a * RGH * (-1.0) ** np.arange(len(t))
    mid = 0.5 * (WINDOW[0] + WINDOW[1]) * math.sqrt(0.3 / 9.81)
    k = int(np.searchsorted(t, mid))
    p[k] += burst * RGH
    return t, p


def test_noise_of_an_alternation_is_its_amplitude():
    """RMS and median |residual| both a (1 - 1/21) = 0.952 a, to the samples whose window is
    cut by rounding; no sample carries more than its share (top 1 % of the samples: 1 % of
    the square); no single-step spike on a level of 0.9 rho g H."""
    from validation.cases.wall_noise import noise
    a = 0.01
    n = noise(*_record(a))
    assert n["rms"] / a == pytest.approx(20 / 21, rel=0.01)
    assert n["median"] / a == pytest.approx(20 / 21, rel=0.01)
    assert n["top1"] == pytest.approx(0.01, rel=0.1)
    assert n["mean"] == pytest.approx(0.9, rel=1e-3)
    assert n["spikes"] == 0
    assert n["dt_ms"] == pytest.approx(0.1, rel=1e-6)


def test_one_burst_carries_the_rms_but_not_the_median():
    """A single sample of 1 rho g H (10^4 a^2 in the square, against about 3500 samples of
    0.907 a^2) takes the RMS to sqrt((3500 * 0.907 + 0.907e4) / 3500) a = 1.87 a and carries
    about 0.907e4 / (0.907e4 + 3500 * 0.907) = 74 % of the square, while the median stays
    0.952 a."""
    from validation.cases.wall_noise import noise
    a = 0.01
    base = noise(*_record(a))
    n = noise(*_record(a, burst=1.0))
    samples = n["samples"]
    q = (20 / 21) ** 2
    want_rms = math.sqrt((samples * q + 1e4 * q) / samples) * a
    assert n["rms"] == pytest.approx(want_rms, rel=0.03)
    assert n["top1"] == pytest.approx(1e4 * q / (1e4 * q + samples * q), abs=0.03)
    assert n["median"] == pytest.approx(base["median"], rel=0.01)
