"""Checkpoints: round trip across rank counts, atomic replacement, validation errors.

Serial: ``pytest tests/test_io_checkpoint.py``; MPI: ``mpirun -n 2`` / ``-n 3`` with
``python -m mpi4py -m pytest --with-mpi -m mpi``.
"""
import os

import numpy as np
import pytest
from mpi4py import MPI

from conftest import assert_all, sub_comm

import cpmpar.env  # noqa: F401
import h5py

from cpmpar.errors import CheckpointError
from cpmpar.io import prev_path, read_checkpoint, scene_hash, write_checkpoint
from cpmpar.particles import FIELDS

SCENE = '[scene]\nname = "ckpt"\nspacing = 0.01\n'
OTHER = '[scene]\nname = "other"\nspacing = 0.02\n'


def make_particles(rank, n, dim=2, seed=0):
    rng = np.random.default_rng(7919 * seed + rank)
    out = {}
    for k, (dt, vec) in FIELDS.items():
        shape = (n, dim) if vec else (n,)
        if np.issubdtype(dt, np.integer):
            out[k] = rng.integers(-120, 120, size=shape).astype(dt)
        else:
            out[k] = rng.normal(scale=10.0, size=shape).astype(dt)
    out["gid"] = (rank * 1000003 + np.arange(n) * 7 + seed).astype(np.int64)
    return out


def meta_for(step, text=SCENE):
    return {"step": step, "time": 0.01 * step, "dt": np.float64(1e-3), "scene": text,
            "schedule": {"fields_next": 0.05, "probes_next": 0.011, "n_fields": np.int64(3)},
            "box": np.array([0.0, 1.0])}


def same(got, expect):
    """'' if the particle sets are equal (matched by gid) and bit-identical in every field."""
    if len(got["gid"]) != len(expect["gid"]):
        return f"{len(got['gid'])} particles recovered, {len(expect['gid'])} written"
    a, b = np.argsort(got["gid"]), np.argsort(expect["gid"])
    for k, (dt, _) in FIELDS.items():
        want = np.asarray(expect[k])[b]
        if got[k].dtype != np.dtype(dt) or got[k][a].tobytes() != want.tobytes():
            return f"field {k} differs"
    return ""


def guarded(fn, *args):
    """Run a rank-local check; an exception becomes its message (the collective assert
    after it is still reached by every rank)."""
    try:
        return fn(*args) or ""
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"


def concat(parts):
    return {k: np.concatenate([p[k] for p in parts]) for k in FIELDS}


# ---------------------------------------------------------------------------------------
def test_scene_hash():
    assert scene_hash(SCENE) == scene_hash(str(SCENE))
    assert len(scene_hash(SCENE)) == 16 and scene_hash(SCENE) != scene_hash(OTHER)
    int(scene_hash(SCENE), 16)


def test_roundtrip_and_prev_serial(comm, tmp_path):
    if comm.size != 1:
        pytest.skip("serial test")
    path = str(tmp_path / "checkpoint.h5")
    p1, p2 = make_particles(0, 300, seed=1), make_particles(0, 280, seed=2)
    write_checkpoint(comm, path, p1, meta_for(10))
    assert not os.path.exists(prev_path(path))
    write_checkpoint(comm, path, p2, meta_for(20))
    assert prev_path(path) == str(tmp_path / "checkpoint.prev.h5")
    got, meta = read_checkpoint(comm, path, expect_scene_hash=scene_hash(SCENE))
    assert same(got, p2) == ""
    assert meta["step"] == 20 and meta["dt"] == 1e-3 and meta["scene"] == SCENE
    assert meta["scene_hash"] == scene_hash(SCENE)
    assert meta["schedule"] == {"fields_next": 0.05, "probes_next": 0.011, "n_fields": 3}
    assert meta["box"] == [0.0, 1.0]
    old, ometa = read_checkpoint(comm, prev_path(path))
    assert same(old, p1) == "" and ometa["step"] == 10
    assert not os.path.exists(path + ".tmp")
    # a third write rotates again: prev now holds step 20
    write_checkpoint(comm, path, p1, meta_for(30))
    assert read_checkpoint(comm, prev_path(path))[1]["step"] == 20


def test_failed_commit_keeps_previous_checkpoint(comm, tmp_path, monkeypatch):
    """A crash between writing the .tmp and renaming it leaves the old checkpoint intact."""
    if comm.size != 1:
        pytest.skip("serial test")
    path = str(tmp_path / "c.h5")
    p1 = make_particles(0, 50, seed=1)
    write_checkpoint(comm, path, p1, meta_for(1))
    import cpmpar.io.checkpoint as ck

    def boom(tmp, path_, fsync):
        raise OSError("simulated crash before rename")
    monkeypatch.setattr(ck, "_commit", boom)
    with pytest.raises(OSError, match="simulated crash"):
        write_checkpoint(comm, path, make_particles(0, 60, seed=2), meta_for(2))
    monkeypatch.undo()
    got, meta = read_checkpoint(comm, path)
    assert same(got, p1) == "" and meta["step"] == 1
    # a stale .tmp from the crash is simply overwritten by the next checkpoint
    assert os.path.exists(path + ".tmp")
    write_checkpoint(comm, path, make_particles(0, 70, seed=3), meta_for(3))
    assert read_checkpoint(comm, path)[1]["step"] == 3


def test_empty_checkpoint(comm, tmp_path):
    if comm.size != 1:
        pytest.skip("serial test")
    path = str(tmp_path / "e.h5")
    write_checkpoint(comm, path, make_particles(0, 0), meta_for(0))
    got, meta = read_checkpoint(comm, path)
    assert len(got["gid"]) == 0 and got["x"].shape == (0, 2) and meta["step"] == 0


def test_bad_input_raises(comm, tmp_path):
    if comm.size != 1:
        pytest.skip("serial test")
    p = make_particles(0, 5)
    del p["nt"]
    with pytest.raises(ValueError, match="'nt' missing"):
        write_checkpoint(comm, str(tmp_path / "b.h5"), p, meta_for(0))
    with pytest.raises(ValueError, match="JSON"):
        write_checkpoint(comm, str(tmp_path / "b.h5"), make_particles(0, 5), {"x": object()})


# ---------------------------------------------------------------------------------------
@pytest.mark.mpi(min_size=2)
@pytest.mark.uneven
@pytest.mark.timeout(180)
def test_write_on_2_read_on_any(comm, shared_tmp):
    """Written on 2 ranks (one empty) and on all ranks; read back on 1, 2, ... comm.size."""
    for writers, counts in ((2, [37, 0]), (comm.size, [11 * (r + 1) for r in range(comm.size)])):
        path = os.path.join(shared_tmp, f"ck_w{writers}.h5")
        n = counts[comm.rank] if comm.rank < writers else 0
        mine = make_particles(comm.rank, n, seed=writers)
        sub = sub_comm(comm, writers)
        if sub != MPI.COMM_NULL:
            write_checkpoint(sub, path, mine, meta_for(writers))
            sub.Free()
        comm.Barrier()
        parts = comm.gather(mine if comm.rank < writers else None, root=0)
        expect = concat([p for p in parts if p is not None]) if comm.rank == 0 else None
        for readers in range(1, comm.size + 1):
            sub = sub_comm(comm, readers)
            got, msg = None, ""
            if sub != MPI.COMM_NULL:
                got, meta = read_checkpoint(sub, path, expect_scene_hash=scene_hash(SCENE))
                if meta["step"] != writers:
                    msg = "meta step wrong"
                sub.Free()
            pieces = comm.gather(got, root=0)

            def check():
                got_ = [p for p in pieces if p is not None]
                sizes = [len(p["gid"]) for p in got_]
                full = concat(got_)
                if len(got_) != readers:
                    return f"{len(got_)} slices"
                if max(sizes) - min(sizes) > 1:
                    return f"slices not near-equal: {sizes}"
                return same(full, expect) or (
                    "" if full["gid"].tobytes() == expect["gid"].tobytes()
                    else "slices are not contiguous in the global (rank) order")
            msg = msg or (guarded(check) if comm.rank == 0 else "")
            assert_all(comm, msg == "", f"written on {writers}, read on {readers}: {msg}")


@pytest.mark.mpi(min_size=2)
@pytest.mark.uneven
@pytest.mark.timeout(120)
def test_gather_fallback_roundtrip(comm, shared_tmp):
    """Without mpio (forced) rank 0 writes/reads for all; files interchange with mpio."""
    path = os.path.join(shared_tmp, "ck_gather.h5")
    mine = make_particles(comm.rank, 5 + 3 * comm.rank, seed=4)
    write_checkpoint(comm, path, mine, meta_for(4), parallel=False)
    parts = comm.gather(mine, root=0)
    msg = ""
    for parallel in (False, True):
        got, _ = read_checkpoint(comm, path, parallel=parallel)
        pieces = comm.gather(got, root=0)
        if comm.rank == 0:
            msg = msg or guarded(same, concat(pieces), concat(parts))
    assert_all(comm, msg == "", msg)


# ---------------------------------------------------------------------------------------
def _make_bad_files(d):
    """{case: (path, words the message must contain)} of unusable checkpoints."""
    from mpi4py import MPI as _M
    good = os.path.join(d, "good.h5")
    write_checkpoint(_M.COMM_SELF, good, make_particles(0, 500, seed=5), meta_for(5))
    raw = open(good, "rb").read()
    cases = {}
    p = os.path.join(d, "missing.h5")
    cases["missing"] = (p, ["not found"])
    p = os.path.join(d, "random.h5")
    open(p, "wb").write(np.random.default_rng(0).bytes(5000))
    cases["random"] = (p, ["not an HDF5 file"])
    p = os.path.join(d, "truncated.h5")
    open(p, "wb").write(raw[: len(raw) // 2])
    cases["truncated"] = (p, ["truncated"])
    p = os.path.join(d, "nodataset.h5")
    open(p, "wb").write(raw)
    with h5py.File(p, "a") as f:
        del f["particles/u"]
    cases["nodataset"] = (p, ["missing dataset", "particles/u"])
    p = os.path.join(d, "short.h5")
    open(p, "wb").write(raw)
    with h5py.File(p, "a") as f:
        v = f["particles/rho"][:-3]
        del f["particles/rho"]
        f["particles/rho"] = v
    cases["short"] = (p, ["inconsistent", "particles/rho", "(497,)"])
    p = os.path.join(d, "bitflip.h5")
    with h5py.File(good, "r") as f:
        off = f["particles/p"].id.get_offset()
    b = bytearray(raw)
    b[off + 8 * 100 + 3] ^= 0x10
    open(p, "wb").write(bytes(b))
    cases["bitflip"] = (p, ["checksum", "particles/p"])
    p = os.path.join(d, "notckpt.h5")
    with h5py.File(p, "w") as f:
        f["x"] = np.zeros(3)
    cases["notckpt"] = (p, ["not a cpmpar checkpoint"])
    cases["scene"] = (good, ["another scene", "'ckpt'", scene_hash(SCENE), scene_hash(OTHER)])
    return cases


def _check_errors(comm, d):
    cases = None
    if comm.rank == 0:
        try:
            cases = _make_bad_files(d)
        except Exception as exc:
            cases = f"{type(exc).__name__}: {exc}"
    cases = comm.bcast(cases, root=0)
    assert_all(comm, isinstance(cases, dict), f"making the bad files failed: {cases}")
    for case, (path, words) in cases.items():
        expect = scene_hash(OTHER) if case == "scene" else None
        try:
            read_checkpoint(comm, path, expect_scene_hash=expect)
            msg = "no error"
        except CheckpointError as exc:
            text = str(exc)
            msg = ""
            if "\n" in text or path not in text:
                msg = f"message must be one line naming the file: {text!r}"
            missing = [w for w in words if w not in text]
            if missing:
                msg = f"message {text!r} lacks {missing}"
        assert_all(comm, msg == "", f"{case}: {msg}")
    # the good file reads with the right hash
    got, _ = read_checkpoint(comm, cases["scene"][0], expect_scene_hash=scene_hash(SCENE))
    n = comm.allreduce(len(got["gid"]))
    assert_all(comm, n == 500, f"{n} particles")


def test_validation_errors_serial(comm, tmp_path):
    if comm.size != 1:
        pytest.skip("serial test")
    _check_errors(comm, str(tmp_path))


@pytest.mark.mpi(min_size=2)
@pytest.mark.uneven
@pytest.mark.timeout(120)
def test_validation_errors_all_ranks_raise(comm, shared_tmp):
    _check_errors(comm, shared_tmp)


@pytest.mark.mpi(min_size=2)
@pytest.mark.timeout(120)
def test_rank_dependent_meta_does_not_hang(comm, shared_tmp):
    """Per-rank metadata (timers, local counters) differs in length between ranks; the
    collective metadata dataset must still be written with identical bytes (rank 0's), or
    the collective close hangs.  Regression: a 2-rank run hung at its final checkpoint."""
    path = os.path.join(shared_tmp, "ck_meta.h5")
    meta = meta_for(7)
    meta["timers"] = {"neighbours": 0.1 * (comm.rank + 1)}
    meta["stats"] = {"steps": 7, **({"wall_collisions": 3} if comm.rank == 1 else {})}
    write_checkpoint(comm, path, make_particles(comm.rank, 5 + comm.rank, seed=7), meta)
    _, got = read_checkpoint(comm, path, expect_scene_hash=scene_hash(SCENE))
    ok = got["timers"] == {"neighbours": 0.1} and got["stats"] == {"steps": 7}
    assert_all(comm, ok, f"meta {got.get('timers')} {got.get('stats')}")
