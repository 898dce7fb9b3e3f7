"""Restart checkpoints: every persistent particle field of every rank in one HDF5 file.

Layout (see docs/io.md)::

    /                attrs: format = "cpmpar-checkpoint-1", version, dim, n_particles,
                            scene_hash, ranks (rank count that wrote it)
    /meta_json       uint8 (bytes,)  UTF-8 JSON of the caller's ``meta`` dict
    /particles/<f>   one dataset per field of cpmpar.particles.FIELDS, global rank order,
                     attr ``checksum``: order-independent 64-bit hash of the field's values

Writing is atomic: the file is written as ``path + '.tmp'``, closed, then (after a barrier)
rank 0 keeps the current checkpoint as ``<stem>.prev.h5`` and renames the new one into
place, so ``path`` is always either the old or the new complete checkpoint.

Reading validates on rank 0 (file exists, is HDF5 and not truncated, is a checkpoint, has
every dataset with one length, the scene hash matches), broadcasts the verdict so all ranks
raise :class:`cpmpar.errors.CheckpointError` together, then each rank reads a contiguous
near-equal slice (any rank count can restart from any checkpoint; the caller migrates the
particles to their owners) and the field checksums are verified collectively.
"""
import hashlib
import json
import os

import numpy as np

from .. import env  # noqa: F401
from .. import __version__
from ..errors import CheckpointError
from ..particles import FIELDS
import h5py

from .fields import (agree, check_arrays, choose_mode, even_slice, gather_rows, layout,
                     open_file, parallel_mkdir, read_rows, scatter_rows, write_rows)
from .summary import dumps

FORMAT = "cpmpar-checkpoint-1"
_MIX = np.uint64(0x9E3779B97F4A7C15)


def scene_hash(text):
    """First 16 hex digits of the sha256 of the scene text (str)."""
    return hashlib.sha256((text or "").encode("utf-8")).hexdigest()[:16]


def prev_path(path):
    """``<stem>.prev.h5``: where the previous good checkpoint is kept."""
    return os.path.splitext(path)[0] + ".prev.h5"


def _local_checksum(a):
    """Sum mod 2^64 of a bijective mix of every element's bits (order independent)."""
    a = np.ascontiguousarray(a)
    if a.size == 0:
        return 0
    v = a.view(np.dtype(f"u{a.dtype.itemsize}")).astype(np.uint64).ravel()
    with np.errstate(over="ignore"):
        h = (v ^ (v >> np.uint64(31))) * _MIX
        return int(h.sum(dtype=np.uint64))


def _checksum(comm, a):
    return sum(comm.allgather(_local_checksum(a))) % (1 << 64)


def _scene_name(meta):
    if meta.get("scene_name"):
        return str(meta["scene_name"])
    try:
        import tomllib
        return str(tomllib.loads(meta.get("scene", ""))["scene"]["name"])
    except Exception:
        return "?"


# ---------------------------------------------------------------------------------------
def write_checkpoint(comm, path, arrays, meta, parallel=None, fsync=True):
    """Collective: write all ranks' persistent particle fields and ``meta`` to ``path``.

    Parameters
    ----------
    arrays : dict
        This rank's owned particles: every field of ``cpmpar.particles.FIELDS`` (length may
        be 0).
    meta : dict
        JSON-able run state (step, time in s, dt in s, ``scene`` text, ``scene_hash``,
        output-schedule state, ...).  ``scene_hash`` is added from ``scene`` if missing.
    parallel : bool, optional
        Force/forbid the mpio driver (default: use it when h5py has MPI).
    fsync : bool
        fsync the new file before renaming it into place (durability on power loss).

    Returns the path.  Raises ValueError (on every rank) for bad input arrays and OSError
    (on every rank) if the file could not be written or renamed.
    """
    # the metadata is one collective dataset: every rank must write the same bytes, or the
    # collective close hangs; rank 0's copy is the run's (per-rank timers differ)
    meta = dict(comm.bcast(dict(meta), root=0))
    if "scene" in meta and "scene_hash" not in meta:
        meta["scene_hash"] = scene_hash(meta["scene"])
    x = np.asarray(arrays.get("x", np.zeros((0, 0))))
    dims = [d for d in comm.allgather(x.shape[1] if x.ndim == 2 else None) if d]
    dim = dims[0] if dims else int(meta.get("dim", 2))
    prob = check_arrays(arrays, {k: (d, v) for k, (d, v) in FIELDS.items()}, dim)
    try:
        meta_bytes = np.frombuffer(dumps(meta).encode("utf-8"), dtype=np.uint8)
    except (TypeError, ValueError) as exc:
        prob = prob or f"meta is not JSON-able: {exc}"
    prob = agree(comm, prob)
    if prob:
        raise ValueError(f"write_checkpoint: {prob}")

    mode = choose_mode(comm, parallel)
    n = len(arrays["gid"])
    offset, total, counts = layout(comm, n)
    sums = {k: _checksum(comm, np.asarray(arrays[k], dtype=FIELDS[k][0])) for k in FIELDS}
    tmp = path + ".tmp"
    parallel_mkdir(comm, os.path.dirname(os.path.abspath(path)))

    def _attrs(f):
        f.attrs["format"] = FORMAT
        f.attrs["version"] = __version__
        f.attrs["dim"] = int(dim)
        f.attrs["n_particles"] = int(total)
        f.attrs["ranks"] = int(comm.size)
        f.attrs["scene_hash"] = str(meta.get("scene_hash", ""))

    def _create(f, name, dtype, vec):
        d = f.create_dataset(f"particles/{name}", (total, dim) if vec else (total,), dtype=dtype)
        d.attrs["checksum"] = np.uint64(sums[name])
        return d

    prob = None
    if mode == "gather":
        full = {k: gather_rows(comm, np.asarray(arrays[k], dtype=FIELDS[k][0]), counts)
                for k in FIELDS}
        if comm.rank == 0:
            try:
                with h5py.File(tmp, "w") as f:
                    _attrs(f)
                    f.create_dataset("meta_json", data=meta_bytes)
                    for k, (dtype, vec) in FIELDS.items():
                        d = _create(f, k, dtype, vec)
                        if total:
                            d[...] = full[k]
            except Exception as exc:
                prob = f"{tmp}: {exc}"
    else:
        try:
            with open_file(comm, tmp, "w", mode) as f:
                _attrs(f)
                dm = f.create_dataset("meta_json", (len(meta_bytes),), dtype=np.uint8)
                write_rows(dm, 0, meta_bytes if comm.rank == 0 else meta_bytes[:0], mode == "mpio")
                for k, (dtype, vec) in FIELDS.items():
                    write_rows(_create(f, k, dtype, vec), offset, arrays[k], mode == "mpio")
        except Exception as exc:
            prob = f"{tmp}: {exc}"
    prob = agree(comm, prob)
    if prob:
        raise OSError(f"write_checkpoint: {prob}")

    comm.Barrier()
    if comm.rank == 0:
        try:
            _commit(tmp, path, fsync)
        except OSError as exc:
            prob = f"write_checkpoint: cannot move {tmp} to {path}: {exc}"
    prob = comm.bcast(prob, root=0)
    if prob:
        raise OSError(prob)
    return path


def _commit(tmp, path, fsync):
    """Rank 0: keep ``path`` as ``.prev.h5`` and rename ``tmp`` to ``path``."""
    if fsync:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    prev = prev_path(path)
    if os.path.exists(path):
        try:  # a hard link keeps `path` valid at every instant
            link = prev + ".tmp"
            if os.path.lexists(link):
                os.unlink(link)
            os.link(path, link)
            os.replace(link, prev)
        except OSError:
            os.replace(path, prev)
    os.replace(tmp, path)
    if fsync:
        try:
            fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass


# ---------------------------------------------------------------------------------------
def _validate(path, expect_scene_hash):
    """Rank 0: (None, info) if the checkpoint is usable, else (message, None)."""
    if not os.path.exists(path):
        return f"checkpoint {path}: file not found", None
    if not os.path.isfile(path):
        return f"checkpoint {path}: not a regular file", None
    if not h5py.is_hdf5(path):
        return f"checkpoint {path}: not an HDF5 file (corrupt, or not a checkpoint)", None
    try:
        f = h5py.File(path, "r")
    except Exception as exc:
        reason = str(exc).split("(")[-1].rstrip(")") if "(" in str(exc) else str(exc)
        return (f"checkpoint {path}: cannot be opened as HDF5, the file is truncated or "
                f"corrupt ({reason})"), None
    try:
        with f:
            if f.attrs.get("format") != FORMAT:
                return (f"checkpoint {path}: not a cpmpar checkpoint (format attribute "
                        f"{f.attrs.get('format')!r}, expected {FORMAT!r})"), None
            missing = [f"particles/{k}" for k in FIELDS if f"particles/{k}" not in f]
            if "meta_json" not in f:
                missing.insert(0, "meta_json")
            if missing:
                return f"checkpoint {path}: missing dataset(s) {', '.join(missing)}", None
            n, dim = int(f.attrs["n_particles"]), int(f.attrs["dim"])
            bad = []
            for k, (dtype, vec) in FIELDS.items():
                d = f[f"particles/{k}"]
                want = (n, dim) if vec else (n,)
                if d.shape != want:
                    bad.append(f"particles/{k} has shape {d.shape}, expected {want}")
                elif d.dtype != np.dtype(dtype):
                    bad.append(f"particles/{k} has dtype {d.dtype}, expected {np.dtype(dtype)}")
            if bad:
                return (f"checkpoint {path}: inconsistent datasets ({n} particles): "
                        f"{'; '.join(bad)}"), None
            try:
                meta = json.loads(f["meta_json"][()].tobytes().decode("utf-8"))
            except Exception as exc:
                return f"checkpoint {path}: meta_json is corrupt ({exc})", None
            sums = {k: int(f[f"particles/{k}"].attrs.get("checksum", -1)) for k in FIELDS}
    except Exception as exc:
        return f"checkpoint {path}: corrupt ({type(exc).__name__}: {exc})", None
    if expect_scene_hash is not None:
        got = meta.get("scene_hash") or (scene_hash(meta["scene"]) if "scene" in meta else "")
        if got != expect_scene_hash:
            return (f"checkpoint {path}: written for another scene ({_scene_name(meta)!r}, "
                    f"scene hash {got or 'none'}); this scene's hash is {expect_scene_hash}"), None
    return None, {"n": n, "dim": dim, "meta": meta, "sums": sums}


def read_checkpoint(comm, path, expect_scene_hash=None, parallel=None):
    """Collective: this rank's contiguous share of the checkpointed particles, and meta.

    Returns ``(arrays, meta)``: ``arrays`` has every field of ``cpmpar.particles.FIELDS``
    for rows ``[start, start+count)`` of the global order, ranks taking near-equal shares.
    Raises :class:`CheckpointError` on every rank if the file is missing, not HDF5,
    truncated or corrupt, lacks a dataset, has inconsistent lengths, fails a checksum, or
    (``expect_scene_hash`` given) was written for another scene.
    """
    verdict = None
    if comm.rank == 0:
        try:
            verdict = _validate(path, expect_scene_hash)
        except Exception as exc:  # never leave the other ranks waiting
            verdict = (f"checkpoint {path}: unreadable ({type(exc).__name__}: {exc})", None)
    prob, info = comm.bcast(verdict, root=0)
    if prob:
        raise CheckpointError(prob)
    n, dim = info["n"], info["dim"]
    start, count = even_slice(n, comm.size, comm.rank)
    mode = choose_mode(comm, parallel)
    out, prob = {}, None
    if mode == "gather":
        full = None
        if comm.rank == 0:
            try:
                with h5py.File(path, "r") as f:
                    full = {k: f[f"particles/{k}"][()] for k in FIELDS}
            except Exception as exc:
                prob = f"checkpoint {path}: read failed ({exc})"
        prob = comm.bcast(prob, root=0)
        if prob:
            raise CheckpointError(prob)
        counts = [even_slice(n, comm.size, r)[1] for r in range(comm.size)]
        for k, (dtype, vec) in FIELDS.items():
            out[k] = scatter_rows(comm, full[k] if full else None, counts,
                                  (dim,) if vec else (), dtype)
    else:
        try:
            # independent transfers: a failing rank cannot block the others' reads
            with open_file(comm, path, "r", mode) as f:
                for k in FIELDS:
                    out[k] = read_rows(f[f"particles/{k}"], start, count, False)
        except Exception as exc:
            prob = f"checkpoint {path}: read failed ({type(exc).__name__}: {exc})"
        prob = agree(comm, prob)
        if prob:
            raise CheckpointError(prob)
    bad = [k for k in FIELDS if _checksum(comm, out[k]) != info["sums"][k]]
    if bad:
        raise CheckpointError(f"checkpoint {path}: corrupt data, checksum mismatch in "
                              f"{', '.join('particles/' + k for k in bad)}")
    return out, info["meta"]
