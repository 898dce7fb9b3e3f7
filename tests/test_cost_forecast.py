"""The cost forecast of `cpmpar check` (cpmpar/cost.py) and the analysis of the accuracy-cost
study (validation/accuracy_cost.py): the rest level and speed scale against hand-computed
values, the forecast against its formula, the cost-model fit on synthetic runs of known
coefficients, the Pareto front and the observed orders against exact sequences."""
import math
import os

import numpy as np
import pytest

from conftest import SCENES, report
from cpmpar import cost, geometry, scene
from cpmpar.particles import FLUID

SWAY = """\
[scene]
name = "sway"
spacing = 0.02

[time]
end = 1.0
cfl = 0.2

[motion]
type = "sway"
amplitude = 0.05
period = 0.5

[[wall]]
polygon = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.6], [0.0, 0.6]]

[[fluid]]
phase = "water"
box = [[0.0, 0.0], [1.0, 0.3]]
"""


def _heavy_y(sc):
    a = geometry.generate(sc)
    return a["xt"][(a["kind"] == FLUID) & (a["phase"] == 0), 1]


def test_rest_level_of_a_rectangle():
    """n cells of l0^2 in a tank 1 m wide fill it to n l0^2 / 1 m."""
    poly = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    for n in (100, 2500, 3050):
        lvl = cost.rest_level(poly, 0.01, n, 0.0)
        want = math.ceil(n / 100) * 0.01          # whole rows of 100 cells
        assert lvl == pytest.approx(want, abs=1e-12), (n, lvl)
    # 1e8 cells of 1e-4 m: the grid is coarsened to 2e6 cells, the level stays a quarter
    assert cost.rest_level(poly, 1e-4, 25_000_000, 0.0) == pytest.approx(0.25, abs=1e-3)


def test_speed_scale_dambreak_column():
    """scenes/dambreak.toml: a 0.1 x 0.2 m column in a 1 m tank settles 0.02 m deep, so the
    dam-break speed is 2 sqrt(g 0.18) = 2.658 m/s, and the step cfl l0 / U = 1.88e-4 s."""
    sc = scene.load(os.path.join(SCENES, "dambreak.toml"))
    u = cost.speed_scale(sc, _heavy_y(sc), sc.walls[0].polygon)
    assert u == pytest.approx(2 * math.sqrt(9.81 * 0.18), rel=1e-9)
    n, dt = cost.steps(sc, u)
    assert dt == pytest.approx(0.1 * 0.005 / u, rel=1e-12) and dt < sc.time.dt_max
    # dt_max (2.5e-4 s) while 2 g t < cfl l0 / dt_max = 2 m/s, i.e. t < 0.1019 s; then
    # cfl l0 / (2 g t) up to t = U / 2g = 0.1355 s; then cfl l0 / U to the end, 0.45 s
    t1, t2 = 2.0 / (2 * 9.81), u / (2 * 9.81)
    want = t1 / 2.5e-4 + 2 * 9.81 * (t2 ** 2 - t1 ** 2) / 2 / 5e-4 + (0.45 - t2) / dt
    assert n == pytest.approx(want, abs=3)
    report(f"dam break: U = {u:.4f} m/s, dt = {dt:.4g} s, {n} steps (integral {want:.1f})")


def test_speed_scale_still_water_and_sway():
    """A level layer has h = 0 (the step is dt_max); a swayed tank moves at A omega."""
    sc = scene.loads(SWAY.replace('type = "sway"', 'type = "none"'))
    assert cost.speed_scale(sc, _heavy_y(sc), sc.walls[0].polygon) == 0.0
    n, dt = cost.steps(sc, 0.0)
    assert dt == pytest.approx(scene.default_dt_max(sc), rel=1e-15) and n == math.ceil(1.0 / dt)
    assert scene.default_dt_max(sc) == pytest.approx(0.2 * 0.02 / math.sqrt(2 * 9.81 * 0.3), rel=1e-12)
    sc = scene.loads(SWAY)
    u = cost.speed_scale(sc, _heavy_y(sc), sc.walls[0].polygon)
    # sampled at 401 times of [0, 1] s: the peak of A omega cos(omega t) is hit at t = 0
    assert u == pytest.approx(0.05 * 2 * math.pi / 0.5, rel=1e-9)


def test_forecast_formula():
    m = {"s0": 1.0, "c0": 2e-3, "c0p": 1e-3, "c1": 5e-6, "c2": 2e-6, "e2": 0.8}
    n, steps, end = 10000, 500, 0.5
    fc = cost.forecast(m, n, steps, end, ranks=(1, 2, 4))
    t1 = 2e-3 + 5e-6 * n
    t2 = 3e-3 + 5e-6 * n / (2 * 0.8)
    t4 = 3e-3 + 5e-6 * n / (4 * 0.8 ** 2)
    for p, t in ((1, t1), (2, t2), (4, t4)):
        assert fc[p][0] == pytest.approx(t * steps / end, rel=1e-12)
        assert fc[p][1] == pytest.approx(1.0 + t * steps, rel=1e-12)
    # a stencil radius of 2.1 sqrt(2) l0 doubles the pairs: c1 + c2 per particle-step
    assert cost.forecast(m, n, steps, end, (1,), radius=2.1 * math.sqrt(2))[1][1] == pytest.approx(
        1.0 + (2e-3 + 7e-6 * n) * steps, rel=1e-12)
    # air particles add c3 per particle-step (a model without c3 has none)
    m3 = dict(m, c3=1e-6)
    assert cost.forecast(m3, n, steps, end, (2,), air=True)[2][1] == pytest.approx(
        1.0 + (3e-3 + 6e-6 * n / (2 * 0.8)) * steps, rel=1e-12)
    assert cost.forecast(m, n, steps, end, (2,), air=True) == cost.forecast(m, n, steps, end, (2,))


def test_check_prints_the_forecast(tmp_path, monkeypatch):
    """check() of the fixed-step hydrostatic scene: steps = end / dt, the forecast from the
    model file's coefficients, and the lines of the report."""
    from mpi4py import MPI
    from cpmpar.check import check, format_report
    import json
    model = {"s0": 1.0, "c0": 1e-3, "c1": 4e-6, "e2": 0.7, "error": {"median": 0.05, "max": 0.2}, "bands": {
        "hydrostatic": {"quantity": "q", "reference": "r", "points": [{"l0": 0.02, "err": 0.01},
                                                                      {"l0": 0.01, "err": 0.002}]}}}
    f = tmp_path / "cost_model.json"
    f.write_text(json.dumps(model))
    monkeypatch.setattr(cost, "MODEL_FILE", str(f))
    sc = scene.load(os.path.join(SCENES, "hydrostatic.toml"))
    r = check(sc, MPI.COMM_SELF)
    assert r["steps"] == 2900 and r["dt"] == 1e-3
    t1 = 1e-3 + 4e-6 * r["total"]
    assert r["forecast"][1][0] == pytest.approx(t1 / 1e-3, rel=1e-12)
    assert r["forecast"][2][1] == pytest.approx(1.0 + (1e-3 + 4e-6 * r["total"] / 1.4) * 2900, rel=1e-12)
    text = format_report(r)
    assert "forecast (wall s per simulated s" in text and "max 20 %" in text
    assert "expected error: q: 0.2 % at l0 = 0.01 m" in text
    report(text.splitlines()[3:6])


def test_check_without_a_model(tmp_path, monkeypatch):
    from mpi4py import MPI
    from cpmpar.check import check, format_report
    monkeypatch.setattr(cost, "MODEL_FILE", str(tmp_path / "none.json"))
    r = check(scene.load(os.path.join(SCENES, "hydrostatic.toml")), MPI.COMM_SELF)
    assert r["forecast"] is None and "no cost model" in format_report(r)


# ---------------------------------------------------------------------------------------
# the study's analysis
def test_pareto_front():
    from validation.accuracy_cost import pareto
    c = [1, 2, 3, 4, 5, 2.5]
    e = [0.5, 0.3, 0.35, 0.1, 0.1, 0.2]
    assert pareto(c, e) == [0, 1, 5, 3]          # 2 (3, 0.35) and 4 (5, 0.1) are beaten
    assert pareto([1, np.nan], [1, 0.1]) == [0]


def test_observed_orders():
    from validation.accuracy_cost import observed_order, richardson_order
    h = np.array([0.04, 0.02, 0.01])
    assert observed_order(h, 3.0 * h ** 2) == pytest.approx(2.0, abs=1e-12)
    assert observed_order(h, 0.5 * h) == pytest.approx(1.0, abs=1e-12)
    assert richardson_order(h, 1.25 + 7.0 * h ** 1.5) == pytest.approx(1.5, abs=1e-12)
    assert math.isnan(richardson_order(np.array([0.04, 0.02, 0.005]), h))   # ratios differ
    assert math.isnan(observed_order([0.1], [0.2]))


def test_cost_model_fit_recovers_known_coefficients():
    """Synthetic runs with wall = s0 + steps (c0 + c1 N) serially and
    s0 + steps (c0 + c0p + c1 N / (2 E2)) on 2 ranks: recovered with E2 given (the benchmark's)
    and with E2 scanned (on the fit's grid of 0.005)."""
    from validation.accuracy_cost import fit_cost_model
    s0, c0, c0p, c1, c2, e2 = 1.5, 2e-3, 1e-3, 6e-6, 3e-6, 0.75
    rows = []
    for n in (500, 2000, 8000):
        for steps in (300, 1200):
            for r in (2.1, 2.6):
                rows.append(dict(ranks=1, status="completed", steps=steps, particles=n, radius=r,
                                 wall_s=s0 + steps * (c0 + (c1 + c2 * ((r / 2.1) ** 2 - 1)) * n)))
    for n in (4000, 16000, 64000):
        rows.append(dict(ranks=2, status="completed", steps=1000, particles=n,
                         wall_s=s0 + 1000 * (c0 + c0p + c1 * n / (2 * e2))))
    for m in (fit_cost_model(rows, e2), fit_cost_model(rows)):
        assert m["s0"] == pytest.approx(s0, rel=1e-8) and m["c0"] == pytest.approx(c0, rel=1e-8)
        assert m["c1"] == pytest.approx(c1, rel=1e-8) and m["e2"] == pytest.approx(e2, rel=1e-8)
        assert m["c2"] == pytest.approx(c2, rel=1e-8) and m["c0p"] == pytest.approx(c0p, rel=1e-7)


def test_study_configurations_change_one_knob():
    """Each configuration differs from its case's default in the one knob it names (the
    connected tank's step scales with its spacing); the count is 1 + the sweep values."""
    from validation.accuracy_cost import CASES, configurations
    for case in CASES:
        for mode in ("quick", "full"):
            cf = configurations(case, mode)
            n = 1 + sum(sum(v != case.default[k] for v in vals) for k, vals in case.sweeps[mode].items())
            assert len(cf) == n
            for label, knob, k in cf[1:]:
                diff = {a for a in k if k[a] != case.default[a]}
                assert diff - {"dt"} == {knob} or diff == {knob}, (case.name, label, diff)


def test_refinement_defects_are_flagged():
    """A finer spacing with a larger error is listed; a monotone sweep is not."""
    from validation.accuracy_cost import refinement_defects
    base = dict(case="sloshing", status="completed", dt_max=2e-3)
    rows = [dict(base, knob="default", l0=0.025, err=0.017), dict(base, knob="l0", l0=0.05, err=0.034),
            dict(base, knob="l0", l0=0.0333, err=0.022)]
    assert refinement_defects(rows, "sloshing") == []
    rows.append(dict(base, knob="l0", l0=0.0125, err=0.02))
    assert refinement_defects(rows, "sloshing") == [("l0", 0.025, 0.0125, 0.017, 0.02)]


def test_bench_efficiency_from_a_results_file(tmp_path):
    """E2 = core-µs serially / core-µs on 2 ranks, the median over the benchmark's cases."""
    import json
    from validation.accuracy_cost import bench_efficiency
    step = lambda ranks, us: {"particles": 1000 * ranks, "us_per_particle_step_core": us}   # noqa: E731
    b = {"step": {"1": {"cases": [dict(step(1, 5.0), particles=2e4), dict(step(1, 6.0), particles=1e5)]},
                  "2": {"cases": [dict(step(2, 6.25), particles=2e4), dict(step(2, 8.0), particles=1e5)]}},
         "connected": {"1": {"cases": [step(1, 4.0)]}, "2": {"cases": [step(2, 5.0)]}}}
    f = tmp_path / "results.json"
    f.write_text(json.dumps(b))
    assert bench_efficiency(str(f)) == pytest.approx(0.8, rel=1e-12)      # 0.8, 0.75, 0.8
    assert bench_efficiency(str(tmp_path / "none.json")) is None
