"""Restart acceptance tests on whole runs (Simulation API and CLI).

* Same rank count: 40 steps in one run and 20 steps + a restart of 20 more (time.end
  extended) give bitwise identical fields.h5 snapshots, probes.h5 / probes.csv /
  fields.xdmf and final checkpoint, serially and on 2 ranks.  The same holds for a restart
  from the older checkpoint (checkpoint.prev.h5) in a directory that already holds the
  later output, with the automatic (CFL) time step: the later snapshots and probe rows are
  dropped and written again, identically.
* The bitwise checks run with ``solver.reuse_pc = 0``: a restart builds a fresh AMG
  hierarchy at its first step where the uninterrupted run may re-use an older one (the
  default), so with re-use the two agree to the solver tolerance, checked to RESTART_TOL.
* Another rank count: a checkpoint written on 2 ranks and continued on 1 (and one written
  on 1 and continued on 2) agrees with the uninterrupted run to RESTART_TOL = 1000 rtol,
  with rtol = solver.rtol = 1e-8, so 1e-5 relative.  Why this tolerance: each pressure solve
  stops at a relative residual of rtol.  A different rank count changes the BoomerAMG
  hierarchy and the order of the floating-point sums, so the solutions differ by up to about
  rtol times the amplification from residual to error.  That amplification is bounded by the
  condition number of the PPE.  We allow a factor of 1000 for it and for the 10 steps of
  accumulation.  Pressures are compared relative to the largest |p|, velocities relative to
  the largest |u|, and positions relative to l0.  Measured without AMG re-use: about 1e-14,
  round-off; with the default re-use the solves differ at the solver tolerance (3e-8 in
  pressure in test_restart_with_amg_reuse_within_tolerance).
"""
import math
import os
import shutil

import numpy as np
import pytest

from conftest import assert_all, report, sub_comm
from run_helpers import (DT, SCENE, SPACING, assert_conforms, assert_probe_rows, by_id,
                         check_xdmf, cli, conforms, load, probes_h5, set_args, sha256,
                         snapshots, summary, run_api)

from cpmpar.io.checkpoint import read_checkpoint

RTOL_SOLVER = 1e-8                 # scene default solver.rtol, checked below
RESTART_TOL = 1e3 * RTOL_SOLVER
EXACT = ["solver.reuse_pc=0"]      # bitwise restarts: a fresh AMG hierarchy every step


def _serial(comm):
    if comm.size != 1:
        pytest.skip("serial test")


def _ckpt(comm, path):
    return read_checkpoint(comm, str(path))


def compare_bitwise(a, b):
    """Problems (list of str) between the outputs of run directories a and b."""
    bad = []
    sa, sb = snapshots(a), snapshots(b)
    if [s[:3] for s in sa] != [s[:3] for s in sb]:
        bad.append(f"snapshot lists differ: {[s[:3] for s in sa]} vs {[s[:3] for s in sb]}")
    for x, y in zip(sa, sb):
        for k in x[3]:
            if not np.array_equal(x[3][k], y[3][k]) or x[3][k].dtype != y[3][k].dtype:
                bad.append(f"snapshot {x[0]} {k} differs")
    ta, ca = probes_h5(a)
    tb, cb = probes_h5(b)
    if not np.array_equal(ta, tb):
        bad.append(f"probes.h5 times differ ({len(ta)} vs {len(tb)} rows)")
    for k in ca:
        if not np.array_equal(ca[k], cb.get(k)):
            bad.append(f"probes.h5 {k} differs")
    for name in ("probes.csv", "fields.xdmf"):
        if sha256(os.path.join(a, name)) != sha256(os.path.join(b, name)):
            bad.append(f"{name} differs")
    return bad


def compare_checkpoints(comm, a, b):
    xa, ma = _ckpt(comm, os.path.join(a, "checkpoint.h5"))
    xb, mb = _ckpt(comm, os.path.join(b, "checkpoint.h5"))
    bad = [f"checkpoint {k} differs" for k in xa if not np.array_equal(xa[k], xb[k])]
    for k in ("time", "step", "dt", "schedule", "scene_hash"):
        if ma[k] != mb[k]:
            bad.append(f"checkpoint meta {k}: {ma[k]} vs {mb[k]}")
    return bad


def _split_vs_whole(comm, root, extra=EXACT):
    """40 steps in one run (whole/) and 20 + 20 after a restart (split/)."""
    whole, split = os.path.join(root, "whole"), os.path.join(root, "split")
    codes = [run_api(comm, whole, 0.04, extra=extra)[0], run_api(comm, split, 0.02, extra=extra)[0]]
    x, m20 = _ckpt(comm, os.path.join(split, "checkpoint.h5"))
    codes.append(run_api(comm, split, 0.04, restart=os.path.join(split, "checkpoint.h5"),
                         extra=extra)[0])
    return whole, split, codes, m20


@pytest.mark.timeout(300)
def test_restart_same_ranks_bitwise_serial(comm, tmp_path):
    _serial(comm)
    whole, split, codes, m20 = _split_vs_whole(comm, str(tmp_path))
    assert codes == [0, 0, 0]
    assert m20["step"] == 20 and m20["ranks"] == 1
    assert compare_bitwise(whole, split) == []
    assert compare_checkpoints(comm, whole, split) == []
    t, _ = assert_probe_rows(split, 40)
    assert len(snapshots(split)) == 5            # t = 0, 0.01, ..., 0.04
    sw, ss = summary(whole), summary(split)
    assert (sw["steps"], sw["steps_this_run"], sw["status"]) == (40, 40, "completed")
    assert (ss["steps"], ss["steps_this_run"], ss["status"]) == (40, 20, "completed")
    assert ss["restarted_from"] == os.path.abspath(os.path.join(split, "checkpoint.h5"))
    # cumulative over the chain: the same solves, so the same iteration statistics
    assert ss["ksp"]["its_total"] == sw["ksp"]["its_total"] and ss["ksp"]["solves"] == 40
    assert ss["wall_s"] > ss["wall_s_this_run"] > 0
    assert check_xdmf(split) == 5 * 9            # per grid: 6 arrays + velocity's 3 slabs
    for d in (whole, split):
        assert_conforms(d)


@pytest.mark.timeout(300)
def test_restart_with_amg_reuse_within_tolerance(comm, tmp_path):
    """With the default solver.reuse_pc the uninterrupted run re-uses AMG hierarchies
    across step 20 while the restart builds a fresh one there: the two agree within
    RESTART_TOL, and both runs did re-use hierarchies."""
    _serial(comm)
    whole, split, codes, m20 = _split_vs_whole(comm, str(tmp_path), extra=())
    assert codes == [0, 0, 0] and m20["step"] == 20
    errs = _compare_tol(whole, split, load(0.04).l0)
    reused = (summary(whole)["ksp"]["amg_reused"], summary(split)["ksp"]["amg_reused"])
    report(f"re-use on, restart at step 20: {reused} of 40 solves re-used; " +
           ", ".join(f"{k} {v:.2e}" for k, v in errs.items()))
    assert min(reused) > 0, reused
    assert max(errs.values()) <= RESTART_TOL, errs
    assert_conforms(split)


@pytest.mark.timeout(300)
def test_restart_from_older_checkpoint_cfl_dt(comm, tmp_path):
    """Automatic dt; restart from checkpoint.prev.h5 inside a copy of the finished run."""
    _serial(comm)
    # dt = cfl l0 / max|u| falls from dt_max = 1 ms to ~0.5 ms as the column collapses
    cfl = ["time.cfl=0.01", "time.dt_max=1e-3", "output.checkpoint_every=0.02"] + EXACT
    a = str(tmp_path / "a")
    code, sc = run_api(comm, a, 0.04, dt=None, extra=cfl)
    assert code == 0 and sc.time.dt is None
    b = str(tmp_path / "b")
    shutil.copytree(a, b)
    _, mprev = _ckpt(comm, os.path.join(b, "checkpoint.prev.h5"))
    _, mlast = _ckpt(comm, os.path.join(b, "checkpoint.h5"))
    # the scheduled checkpoint at the end is not written twice, so .prev is the t = 0.02 one
    assert 0.02 <= mprev["time"] < 0.021 and mlast["time"] == pytest.approx(0.04, abs=1e-15)
    n_steps = summary(a)["steps"]
    assert 0 < mprev["step"] < n_steps
    code, _ = run_api(comm, b, 0.04, restart=os.path.join(b, "checkpoint.prev.h5"), dt=None,
                      extra=cfl)
    assert code == 0
    assert compare_bitwise(a, b) == []
    assert compare_checkpoints(comm, a, b) == []
    t, _ = probes_h5(b)
    d = np.diff(t)
    assert len(t) == n_steps and np.all(d > 0)
    assert d[:-1].min() < 0.8 * d.max(), "the time step did not vary"
    assert summary(b)["steps_this_run"] == n_steps - mprev["step"]
    report(f"CFL dt run: {n_steps} steps, restart from step {mprev['step']} (t = {mprev['time']:.6g} s)")
    assert_conforms(b)


@pytest.mark.timeout(300)
def test_checkpoint_from_2_ranks_continued_on_1(comm, tmp_path):
    """mpirun -n 2 writes the run and its step-20 checkpoint; one rank continues it."""
    _serial(comm)
    a = str(tmp_path / "two")
    r = cli("run", SCENE, "--out", a, "--quiet",
            *set_args(0.03, extra=["output.checkpoint_every=0.02"]), ranks=2)
    assert r.returncode == 0, r.stderr[-2000:]
    assert summary(a)["ranks"] == 2
    assert_conforms(a)
    b = str(tmp_path / "one")
    shutil.copytree(a, b)
    ck = os.path.join(b, "checkpoint.prev.h5")
    x, meta = _ckpt(comm, ck)
    assert meta["step"] == 20 and meta["ranks"] == 2
    code, sc = run_api(comm, b, 0.03, restart=ck)
    assert code == 0 and sc.solver.rtol == RTOL_SOLVER
    assert summary(b)["ranks"] == 1 and summary(b)["steps"] == 30
    errs = _compare_tol(a, b, sc.l0)
    report("2 -> 1 ranks, 10 steps after the restart: " +
           ", ".join(f"{k} {v:.2e}" for k, v in errs.items()) + f" (tolerance {RESTART_TOL:g})")
    assert max(errs.values()) <= RESTART_TOL, errs
    assert_probe_rows(b, 30)
    assert_conforms(b)


def _compare_tol(a, b, l0):
    """Relative differences between the final states and probe histories of a and b."""
    sa, sb = snapshots(a), snapshots(b)
    assert [s[:3] for s in sa] == [s[:3] for s in sb]
    fa, fb = by_id(sa[-1][3]), by_id(sb[-1][3])
    assert np.array_equal(fa["id"], fb["id"]) and np.array_equal(fa["kind"], fb["kind"])
    ta, ca = probes_h5(a)
    tb, cb = probes_h5(b)
    assert np.array_equal(ta, tb)

    def rel(x, y, scale):
        return float(np.max(np.abs(x - y)) / scale) if x.size else 0.0
    errs = {
        "pressure": rel(fa["pressure"], fb["pressure"], np.max(np.abs(fa["pressure"]))),
        "velocity": rel(fa["velocity"], fb["velocity"], np.max(np.abs(fa["velocity"]))),
        "position/l0": rel(fa["position"], fb["position"], l0),
    }
    for k in ca:
        if k.startswith("P_"):
            errs[f"probe {k}"] = rel(ca[k], cb[k], max(np.max(np.abs(ca[k])), 1.0))
        else:
            errs[f"probe {k}/l0"] = rel(ca[k], cb[k], l0)
    return errs


# ---------------------------------------------------------------------------------------
@pytest.mark.mpi(min_size=2)
@pytest.mark.timeout(300)
def test_restart_same_ranks_bitwise_mpi(comm, shared_tmp):
    whole, split, codes, m20 = _split_vs_whole(comm, shared_tmp)
    assert_all(comm, codes == [0, 0, 0], f"exit codes {codes}")
    assert_all(comm, m20["ranks"] == comm.size and m20["step"] == 20, str(m20.get("ranks")))
    bad = compare_checkpoints(comm, whole, split)
    if comm.rank == 0:
        bad += compare_bitwise(whole, split)
        try:
            assert_probe_rows(split, 40)
            check_xdmf(split)
            for d in (whole, split):
                rc, text = conforms(d)
                if rc:
                    bad.append(text)
            s = summary(split)
            if (s["ranks"], s["steps"], s["steps_this_run"]) != (comm.size, 40, 20):
                bad.append(f"summary {s['ranks']} ranks, {s['steps']} steps, {s['steps_this_run']}")
        except AssertionError as exc:
            bad.append(str(exc))
    assert_all(comm, not bad, "; ".join(bad))


@pytest.mark.mpi(min_size=2)
@pytest.mark.timeout(300)
def test_checkpoint_from_1_rank_continued_on_all(comm, shared_tmp):
    """Rank 0 alone runs 30 steps and, separately, 20 steps; all ranks continue the
    20-step checkpoint for 10 more steps.  Agreement within RESTART_TOL."""
    ref, part = os.path.join(shared_tmp, "ref1"), os.path.join(shared_tmp, "part1")
    solo = sub_comm(comm, 1)
    codes, bad = [], []
    if comm.rank == 0:
        try:
            codes = [run_api(solo, ref, 0.03)[0], run_api(solo, part, 0.02)[0]]
        except Exception as exc:     # do not leave the other ranks waiting
            bad.append(f"serial runs failed: {exc!r}")
        solo.Free()
    assert_all(comm, not bad, "; ".join(bad))
    code, sc = run_api(comm, part, 0.03, restart=os.path.join(part, "checkpoint.h5"))
    codes.append(code)
    if comm.rank == 0:
        try:
            errs = _compare_tol(ref, part, sc.l0)
            report(f"1 -> {comm.size} ranks, 10 steps after the restart: " +
                   ", ".join(f"{k} {v:.2e}" for k, v in errs.items()))
            if max(errs.values()) > RESTART_TOL:
                bad.append(f"differences above {RESTART_TOL:g}: {errs}")
            assert_probe_rows(part, 30)
            rc, text = conforms(part)
            if rc:
                bad.append(text)
            if summary(part)["ranks"] != comm.size:
                bad.append("summary ranks")
        except AssertionError as exc:
            bad.append(str(exc))
    assert_all(comm, all(c == 0 for c in codes), f"exit codes {codes}")
    assert_all(comm, not bad, "; ".join(bad))


@pytest.mark.timeout(60)
def test_no_sliver_last_step():
    """The clock reaches the end without a round-off-sized step (the PPE source scales as
    1/dt^2): fixed steps that add up to the end time with round-off stop there; a remainder
    of 1.2 steps is taken as two equal steps of 0.6; a remainder of 0.7 steps as one."""
    from types import SimpleNamespace
    from cpmpar.simulation import END_TOL, Simulation
    sim = Simulation.__new__(Simulation)
    sim.dt_cap = math.inf
    for end, t, dt, want in ((2.9, 2.9 - 2.1e-13, 1e-3, None), (1.0, 1.0 - 1.2e-3, 1e-3, 0.6e-3),
                             (1.0, 1.0 - 0.7e-3, 1e-3, 0.7e-3), (1.0, 1.0 - 1e-3 * (1 + 1e-12), 1e-3, 1e-3)):
        sim.scene = SimpleNamespace(time=SimpleNamespace(dt=dt, end=end))
        sim.t = t
        if want is None:
            assert end - t < END_TOL * dt        # the loop stops: no step is taken
            continue
        got = sim.choose_dt()
        assert abs(got - want) < 1e-15, (end, t, got, want)
