"""Post-processing: probe spectrum (synthetic 6.12 Hz signal) and PNG plots."""
import os

import numpy as np
import pytest

from conftest import report

from cpmpar.io import FieldWriter, ProbeWriter
from cpmpar.particles import FIELDS
from cpmpar.post import plot_probes, plot_run, spectrum
from cpmpar.post.plot import choose
from cpmpar.post.spectrum import uniform

F0 = 6.12          # Hz


def _serial(comm):
    if comm.size != 1:
        pytest.skip("serial test")


def _signal_run(comm, out, variable_dt=True, seed=0):
    rng = np.random.default_rng(seed)
    n = 6000
    dt = 2e-3 * (rng.uniform(0.6, 1.4, n) if variable_dt else np.ones(n))
    t = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    p = (500.0 + 120.0 * np.sin(2 * np.pi * F0 * t + 0.4) + 30.0 * np.sin(2 * np.pi * 1.7 * t)
         + 40.0 * rng.normal(size=n))
    h = 0.2 + 0.01 * np.sin(2 * np.pi * F0 * t)
    with ProbeWriter(comm, out, ["P_wall", "H_left"], units={"P_wall": "Pa", "H_left": "m"}) as pw:
        for ti, pi, hi in zip(t, p, h):
            pw.append(ti, [pi, hi])
    return t


@pytest.mark.parametrize("variable_dt", [True, False])
def test_spectrum_finds_6_12_hz(comm, tmp_path, variable_dt):
    _serial(comm)
    out = str(tmp_path)
    t = _signal_run(comm, out, variable_dt)
    res = spectrum(out, "P_wall", after=1.0)
    err = abs(res["dominant_hz"] - F0) / F0
    report(f"spectrum (variable dt={variable_dt}): dominant {res['dominant_hz']:.4f} Hz, "
           f"error {100 * err:.3f} %, {res['n_samples']} samples, dt {res['dt']:.3e} s")
    assert err < 0.005
    assert res["n_samples"] == int(np.count_nonzero(t >= 1.0))
    assert abs(res["dt"] - (t[-1] - t[t >= 1.0][0]) / (res["n_samples"] - 1)) < 1e-12
    assert res["freq_hz"].shape == res["power"].shape and res["freq_hz"][0] == 0.0
    # the 1.7 Hz component is a secondary peak, well below the dominant one
    k1 = np.argmin(np.abs(res["freq_hz"] - 1.7))
    k0 = np.argmin(np.abs(res["freq_hz"] - F0))
    assert res["power"][k1] < res["power"][k0] / 4
    data = np.loadtxt(os.path.join(out, "spectrum_P_wall.csv"), delimiter=",", skiprows=1)
    assert open(os.path.join(out, "spectrum_P_wall.csv")).readline().strip() == "freq_hz,power"
    np.testing.assert_allclose(data[:, 0], res["freq_hz"], rtol=1e-8)
    assert open(os.path.join(out, "spectrum_P_wall.png"), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(KeyError, match="P_wall, H_left"):
        spectrum(out, "nope")


def test_uniform_resampling():
    t = np.array([0.0, 0.1, 0.3, 0.4])
    tu, yu, dt = uniform(t, 2 * t + 1)
    assert dt == pytest.approx(0.4 / 3) and np.allclose(np.diff(tu), dt)
    assert np.allclose(yu, 2 * tu + 1)
    te = np.arange(5) * 0.25
    assert uniform(te, te)[0] is not None and uniform(te, te)[2] == 0.25


def _fields_run(comm, out, n_snap=4):
    fw = FieldWriter(comm, out, '[scene]\nname = "p"\nspacing = 0.02\n', 2,
                     phase_names=["water", "air"])
    g = np.stack(np.meshgrid(np.arange(0, 1, 0.02), np.arange(0, 0.4, 0.02)), -1).reshape(-1, 2)
    n = len(g)
    for i in range(n_snap):
        arr = {k: np.zeros((n, 2) if v else n, d) for k, (d, v) in FIELDS.items()}
        arr["gid"] = np.arange(n)
        arr["x"] = g + 0.001 * i
        arr["p"] = 9810.0 * (0.4 - g[:, 1])
        arr["phase"] = (g[:, 1] > 0.2).astype(np.int8)
        arr["kind"] = ((g[:, 0] < 0.05) | (g[:, 0] > 0.95) | (g[:, 1] < 0.05)).astype(np.int8)
        fw.write(0.1 * i, 10 * i, 1e-3, arr)


def test_plot_run_and_probes(comm, tmp_path):
    _serial(comm)
    out = str(tmp_path)
    _fields_run(comm, out)
    _signal_run(comm, out)
    import matplotlib.image as mpimg
    pngs = plot_run(out, times=[0.0, 0.19, 0.21])         # nearest: 0.0, 0.2 (0.19 and 0.21)
    assert [os.path.basename(p) for p in pngs] == ["pressure_000000.png", "phase_000000.png",
                                                   "pressure_000002.png", "phase_000002.png"]
    for p in pngs:
        img = mpimg.imread(p)
        assert img.shape[0] > 200 and img.shape[1] > 400
        assert img[..., :3].std() > 0.05               # not a blank canvas
    assert len(plot_run(out)) == 8                      # all 4 snapshots
    path = plot_probes(out)
    assert os.path.basename(path) == "probes.png" and mpimg.imread(path).shape[0] > 300


def test_choose_at_most_12():
    snaps = [(i, 0.1 * i, i) for i in range(30)]
    c = choose(snaps)
    assert len(c) == 12 and c[0] == 0 and c[-1] == 29 and c == sorted(set(c))
    assert choose(snaps[:5]) == [0, 1, 2, 3, 4]
    assert choose(snaps, times=[1.04, 1.06, 100.0]) == [10, 11, 29]
    assert choose([]) == []


def test_spectrum_removes_a_drifting_mean(comm, tmp_path):
    """A 6.12 Hz ringing of 150 Pa on a pressure that drifts by 3 kPa over the 1 s window
    (the pocket pressure after an impact): the linear detrend finds 6.12 Hz within 1 %, while
    removing only the mean leaves the drift's leakage as the largest peak, below 2 Hz."""
    _serial(comm)
    out = str(tmp_path)
    t = np.arange(0.0, 1.0, 1e-3)
    p = 3000.0 * t + 150.0 * np.sin(2 * np.pi * F0 * t)
    with ProbeWriter(comm, out, ["P_A1"], units={"P_A1": "Pa"}) as pw:
        for ti, pi in zip(t, p):
            pw.append(ti, [pi])
    lin = spectrum(out, "P_A1", write=False)["dominant_hz"]
    mean = spectrum(out, "P_A1", write=False, detrend="mean")["dominant_hz"]
    report(f"spectrum of a drifting ringing: linear detrend {lin:.4f} Hz, mean only {mean:.4f} Hz")
    assert abs(lin / F0 - 1) < 0.01, lin
    assert mean < 2.0, mean
    with pytest.raises(ValueError, match="linear, mean"):
        spectrum(out, "P_A1", write=False, detrend="quadratic")
