"""A run: the clock, the output schedules, checkpoints, signals, progress and the summary.

:class:`Simulation` owns a :class:`cpmpar.stepper.Stepper` and the output handlers
(Dedalus-style: each handler has its own schedule).  The loop is

    while t < end:
        dt = fixed, or cfl l0 / max|u| capped by dt_max          (collective)
        stepper.step(t, dt)
        probes (every step or every probes_every s), fields (every fields_every s),
        checkpoint (every checkpoint_every s of sim time or checkpoint_wall s of wall time,
        and on SIGTERM/SIGUSR1), progress line (every progress_every wall s)

A run that fails (solver, instability) or is stopped by a signal leaves its last checkpoint,
readable fields.h5/probes.h5/probes.csv, log.txt and a summary.json saying what happened.
Exit codes are in :data:`EXIT_CODES`.

Signals (:mod:`cpmpar.signals`): SIGTERM and SIGUSR1 both mean "checkpoint and stop".  A
signal is acted on after the step in progress, or before the first step when it arrived
during start-up (the CLI installs the handlers before the particles are generated).  The run
then writes ``checkpoint.h5`` and exits with code 75, and summary.json has
``"status": "checkpointed"``.

summary.json is cumulative over a restart chain: ``steps``, ``wall_s``, ``phase_s`` and the
``ksp`` iteration statistics include the runs before the checkpoint.  ``steps_this_run`` and
``wall_s_this_run`` cover this process only.  ``dominant_frequency_hz`` holds, for every pressure
probe, the dominant frequency of its history over ``t >= output.spectrum_after``
(:func:`dominant_frequencies`).
"""
import math
import os
import time
from dataclasses import replace

import numpy as np

from . import __version__
from . import signals
from .errors import CheckpointError, CpmparError, InstabilityError, StepError
from .io.checkpoint import read_checkpoint, scene_hash as _text_hash, write_checkpoint
from .io.fields import FieldWriter
from .io.logs import setup_logging
from .io.probes import ProbeWriter
from .io.rundir import RunLock, check_owner
from .io.summary import write_summary
from .scene import OutputCfg, SCHEMA, default_dt_max
from .stepper import Stepper

EXIT_OK = 0
EXIT_CHECKPOINTED = 75   # stopped by SIGTERM/SIGUSR1 after writing a checkpoint: restart it
EXIT_CODES = {0: "finished", 2: "bad scene or input", 3: "pressure solve failed",
              4: "bad checkpoint", 5: "numerical instability",
              75: "checkpointed after SIGTERM/SIGUSR1; restart with --restart"}

CHECKPOINT = "checkpoint.h5"
END_TOL = 1e-6   # a run within this fraction of a step of its end time is at the end
# below this per rank a run warns (communication dominates): the main job (3033 particles)
# runs 1.38 times faster on 2 ranks than on 1 (185 s against 134 s: docs/performance.md)
MIN_PARTICLES_PER_RANK = 1000


def scene_hash(scene):
    """Hash of everything in the scene that a restart must match: all of it except the end
    time and the output settings (so a run can be extended), independent of comments,
    whitespace and of --set versus editing the file."""
    out_defaults = OutputCfg(**{k: (tuple(f.default) if isinstance(f.default, list) else f.default)
                               for k, f in SCHEMA["output"].items()})
    core = replace(scene, time=replace(scene.time, end=0.0), output=out_defaults, text="", path="")
    return _text_hash(repr(core))


class Simulation:
    """One run of a scene.

    Parameters
    ----------
    scene : cpmpar.scene.Scene
    comm : mpi4py communicator
    out_dir : output directory (default: the scene's output.dir)
    restart : path of a checkpoint to continue from (any rank count)
    quiet : no progress lines on stdout
    """

    def __init__(self, scene, comm, out_dir=None, restart=None, quiet=False, handle_signals=True,
                 overwrite=False):
        # handlers first, so a signal during the start-up (particle generation, AMG set-up)
        # is recorded and acted on before the first step
        self.handle_signals = handle_signals
        self._prev_handlers = signals.install() if handle_signals else {}
        self.lock = None
        try:
            self._init(scene, comm, out_dir, restart, quiet, overwrite)
        except BaseException:
            signals.restore(self._prev_handlers)
            self._prev_handlers = {}
            if self.lock is not None:
                self.lock.release()
            raise

    def _init(self, scene, comm, out_dir, restart, quiet, overwrite):
        self.scene = scene
        self.comm = comm
        self.out = out_dir or scene.out_dir
        self.quiet = quiet
        self.t_wall0 = time.perf_counter()
        self.hash = scene_hash(scene)
        # before anything is written: not over another scene's run, not beside a running one
        check_owner(comm, self.out, scene.scene.name, self.hash, restart, overwrite)
        self.lock = RunLock(comm, self.out)
        self.log = setup_logging(comm, self.out, quiet=quiet)
        if self.lock.taken_over:
            self.log.warning(f"took over the lock of an earlier run that no longer runs "
                             f"(pid {self.lock.taken_over.get('pid')})")
        self.t = 0.0
        self.step_no = 0
        self.dt = scene.time.dt or 0.0
        self.dt_cap = math.inf    # the cap on dt after a failed step (see _step)
        self.retries = {}         # failed steps retried, by cause
        self.sched = {"fields": 0.0, "probes": 0.0, "checkpoint": scene.output.checkpoint_every or math.inf}
        self.restarted_from = None
        self.wall_before = 0.0      # wall s of the runs before the checkpoint (restart chain)
        self.io_s = 0.0
        self.signal = None
        arrays, dstate, meta = None, None, None
        if restart:
            arrays, meta = read_checkpoint(comm, restart, expect_scene_hash=self.hash)
            self.t = float(meta["time"])
            self.step_no = int(meta["step"])
            self.dt = float(meta["dt"])
            self.dt_cap = math.inf if meta.get("dt_cap") is None else float(meta["dt_cap"])
            self.retries = dict(meta.get("step_retries", {}))
            self.sched = {k: (math.inf if v is None else float(v)) for k, v in meta["schedule"].items()}
            dstate = {k: _from_json(v) for k, v in meta["decomposition"].items()}
            self.restarted_from = os.path.abspath(restart)
            self.wall_before = float(meta.get("wall_s") or 0.0)
            self.io_s = float(meta.get("io_s") or 0.0)
        self.step0 = self.step_no
        pstate = None
        if meta is not None:
            pstate = meta.get("pockets")
            slots = meta.get("pocket_slots")
            if pstate is not None and slots is not None and int(slots) != scene.output.pocket_slots:
                raise CheckpointError(f"checkpoint {restart}: written with output.pocket_slots = {slots}, "
                                      f"this run has {scene.output.pocket_slots}; the probe files' "
                                      f"pocket columns must stay the same across a restart")
        self.stepper = Stepper(scene, comm, arrays=arrays, t0=self.t, decomposition_state=dstate,
                               pockets_state=pstate)
        if meta is not None:
            for k, v in meta.get("stats", {}).items():
                self.stepper.stats[k] = v
            for k, v in meta.get("timers", {}).items():
                self.stepper.timers.s[k] = v
        phase_names = [p.name for p in scene.phases]
        rt = self.t if restart else None
        self.fields = FieldWriter(comm, self.out, scene.text, scene.dim, restart_time=rt,
                                  phase_names=phase_names)
        self.probe_names = self.stepper.probe_names()
        self.probes = None
        if self.probe_names:
            self.probes = ProbeWriter(comm, self.out, self.probe_names, restart_time=rt,
                                      units=self.stepper.probe_units())
        self.counts = self.stepper.counts()
        self.energy0 = (meta or {}).get("energy_initial") or self.stepper.energy()[0]
        if meta is not None:
            # the ledger of the runs before the checkpoint (rank 0 carries it)
            if comm.rank == 0:
                self.stepper.ledger.sums.update(meta.get("energy_ledger", {}))
        self.last_fields_t = self.t if restart else None
        self.last_checkpoint_step = None
        self.status = "running"
        self.log.info(f"cpmpar {__version__}: scene {scene.scene.name!r}, {comm.size} rank(s), "
                      f"particles {self.counts}, l0 = {scene.l0:g} m"
                      + (f", restarted from {restart} at t = {self.t:g} s, step {self.step_no}"
                         if restart else ""))
        self.log.info("physics:\n" + "\n".join(self.stepper.models.lines()))
        self.pocket_counts = dict(meta.get("pocket_events", {})) if meta is not None else {}
        self._log_pockets()
        total = sum(self.counts.values())
        if comm.size > 1 and total < MIN_PARTICLES_PER_RANK * comm.size:
            self.log.warning(f"{comm.size} ranks for {total} particles: fewer than "
                             f"{MIN_PARTICLES_PER_RANK} per rank, so communication dominates the "
                             f"step (docs/performance.md); fewer ranks would be faster")

    # ------------------------------------------------------------------------------------
    def _log_pockets(self):
        """Log the pocket model's events since the last call (one line each) and count them."""
        for e in self.stepper.pop_pocket_events():
            self.pocket_counts[e["event"]] = self.pocket_counts.get(e["event"], 0) + 1
            slot = f", slot {e['slot']}" if e.get("slot") else ""
            self.log.info(f"pocket {e['pocket']} {e['event']} at t = {e['t']:.6g} s: "
                          f"V = {e['volume_m2']:.5g} m^2, p = {e['p_gauge_pa']:.5g} Pa gauge"
                          f"{slot} ({e['detail']})")

    def _stop_requested(self):
        """Collective: True when any rank has recorded SIGTERM/SIGUSR1 (handled runs only)."""
        mine = (signals.pending() if self.handle_signals else None) or 0
        if self.comm.size > 1:
            from mpi4py import MPI
            mine = self.comm.allreduce(mine, op=MPI.MAX)
        if mine:
            self.signal = signals.name(mine)
        return bool(mine)

    def _checkpoint_and_stop(self):
        self.write_checkpoint()
        signals.clear()
        self.status = "checkpointed"
        self.log.warning(f"{self.signal} received: checkpoint written at t = {self.t:.6g} s, "
                         f"step {self.step_no}; exit {EXIT_CHECKPOINTED} "
                         f"(restart with --restart {os.path.join(self.out, CHECKPOINT)})")
        return EXIT_CHECKPOINTED

    def wall_s(self):
        """Wall seconds of the whole run: the runs before the checkpoint plus this one."""
        return self.wall_before + (time.perf_counter() - self.t_wall0)

    def choose_dt(self):
        """Fixed dt, or cfl l0 / max|u| (and, with time.accel_limit, 2 cfl sqrt(l0 / max|a|)),
        capped by dt_max; after a failed step, also by ``dt_cap``, which doubles each step
        until it no longer binds (collective)."""
        tc = self.scene.time
        if tc.dt is not None:
            dt = tc.dt
            if self.dt_cap < dt:
                dt = self.dt_cap
            else:
                self.dt_cap = math.inf
        else:
            umax = self.stepper.max_speed()
            dt_max = tc.dt_max or self.default_dt_max()
            dt = min(dt_max, tc.cfl * self.scene.l0 / umax) if umax > 0 else dt_max
            if tc.accel_limit:
                # acceleration limit (impacts): dt <= 2 cfl sqrt(l0 / a_max) of the last step
                dt = min(dt, 2.0 * tc.cfl * math.sqrt(self.scene.l0 / self.stepper.a_max))
            if self.dt_cap < dt:
                dt = self.dt_cap
            else:
                self.dt_cap = math.inf
            if dt < tc.dt_min:
                raise InstabilityError(f"automatic time step {dt:.3g} s fell below time.dt_min = "
                                       f"{tc.dt_min:g} s (max |u| = {umax:.3g} m/s)")
        remaining = self.scene.time.end - self.t
        # Reach the end without a sliver of a step (the PPE source scales as 1/dt^2, so a
        # step of round-off size blows up): the last step is the remainder when that is at
        # least half a step (or within round-off of one step), and a remainder between 1 and
        # 1.5 steps is split in two.  This is a deterministic function of (t, dt), so a
        # restarted run steps like an uninterrupted one.
        if remaining < dt * (1 + END_TOL):
            return remaining if remaining < dt * (1 - 1e-9) or remaining > dt * (1 + 1e-9) else dt
        if remaining < 1.5 * dt:
            return 0.5 * remaining
        return dt

    def default_dt_max(self):
        """time.dt_max when the scene leaves it out (:func:`cpmpar.scene.default_dt_max`)."""
        return default_dt_max(self.scene)

    # ------------------------------------------------------------------------------------
    def write_fields(self):
        self.last_fields_t = self.t
        t0 = time.perf_counter()
        self.fields.write(self.t, self.step_no, self.dt, self.stepper.ps.owned())
        self.io_s += time.perf_counter() - t0

    def write_checkpoint(self):
        t0 = time.perf_counter()
        if self.probes:
            self.probes.flush()
        st = self.stepper
        meta = {
            "time": self.t, "step": self.step_no, "dt": self.dt,
            "dt_cap": None if math.isinf(self.dt_cap) else self.dt_cap,
            "step_retries": self.retries, "scene": self.scene.text,
            "scene_name": self.scene.scene.name, "scene_hash": self.hash,
            "schedule": {k: (None if math.isinf(v) else v) for k, v in self.sched.items()},
            "decomposition": {k: _to_json(v) for k, v in st.decomposition_state().items()},
            "stats": dict(st.stats), "timers": dict(st.timers.s), "ranks": self.comm.size,
            "energy_initial": self.energy0, "energy_ledger": st.energy()[1],
            "wall_s": self.wall_s(), "io_s": self.io_s + (time.perf_counter() - t0),
        }
        if st.models.pockets is not None:
            meta["pockets"] = st.models.pockets.state()
            meta["pocket_slots"] = self.scene.output.pocket_slots
            meta["pocket_events"] = dict(self.pocket_counts)
        write_checkpoint(self.comm, os.path.join(self.out, CHECKPOINT), st.ps.owned(), meta)
        self.io_s += time.perf_counter() - t0
        self.last_checkpoint_wall = time.perf_counter()
        self.last_checkpoint_step = self.step_no

    def run(self):
        """Run to the scene's end time.  Returns the exit code (0, or 75 after a signal)."""
        try:
            return self._run()
        finally:
            signals.restore(self._prev_handlers)
            self._prev_handlers = {}

    def _run(self):
        sc = self.scene
        oc = sc.output
        end = sc.time.end
        self.last_checkpoint_wall = time.perf_counter()
        last_progress = -math.inf
        steps_here = 0
        t_loop = time.perf_counter()
        n_total = sum(self.counts.values())
        code = EXIT_OK
        try:
            if self.restarted_from is None:
                self.write_fields()
                self.sched["fields"] = oc.fields_every if oc.fields_every > 0 else math.inf
            if self._stop_requested():          # a signal during the start-up
                code = self._checkpoint_and_stop()
                self._finish()
                return code
            while self.t < end - END_TOL * max(self.dt, 1e-30):
                self.dt = self.choose_dt()
                want_probes = self.probes is not None and (
                    oc.probes_every == 0 or self.t + self.dt >= self.sched["probes"] - 1e-12)
                info = self._step(want_probes)
                self._log_pockets()
                self.t += self.dt
                self.step_no += 1
                steps_here += 1
                if want_probes:
                    t0 = time.perf_counter()
                    self.probes.append(self.t, self.stepper.probe_values)
                    self.io_s += time.perf_counter() - t0
                    if oc.probes_every > 0:
                        self.sched["probes"] = self._next(self.sched["probes"], oc.probes_every)
                if self.t >= self.sched["fields"] - 1e-12:
                    self.write_fields()
                    self.sched["fields"] = self._next(self.sched["fields"], oc.fields_every)
                ck = self.t >= self.sched["checkpoint"] - 1e-12
                if ck:
                    self.sched["checkpoint"] = self._next(self.sched["checkpoint"], oc.checkpoint_every)
                if oc.checkpoint_wall > 0:
                    ck = ck or self.comm.bcast(time.perf_counter() - self.last_checkpoint_wall
                                               >= oc.checkpoint_wall, root=0)
                if self._stop_requested():
                    code = self._checkpoint_and_stop()
                    break
                if ck:
                    self.write_checkpoint()
                now = time.perf_counter()
                if now - last_progress >= oc.progress_every or self.t >= end - 1e-12:
                    last_progress = now
                    el = now - t_loop
                    rate = steps_here * n_total / el if el > 0 else 0.0
                    remaining = (end - self.t) / self.dt * (el / steps_here) if self.dt > 0 else 0.0
                    self.log.info(f"t = {self.t:.4f}/{end:g} s  step {self.step_no}  dt {self.dt:.2e}  "
                                  f"its {info['its']}  {rate:.3g} particle-steps/s  "
                                  f"ETA {_hms(remaining)}")
            else:
                if self.last_fields_t != self.t:
                    self.write_fields()
                if self.last_checkpoint_step != self.step_no:
                    # not twice at the same step: checkpoint.prev.h5 stays the older one
                    self.write_checkpoint()
                self.status = "completed"
        except CpmparError as exc:
            self.status = f"failed: {exc}"
            self.log.error(str(exc))
            self._finish()
            raise
        self._finish()
        return code

    def _step(self, want_probes):
        """One step from self.t with self.dt; a failed step (pressure solve, non-finite
        value, CFL) is retried from the state before it with dt/2, up to time.max_halvings
        times, and the step then grows back by 2 per step.  When the retries are exhausted
        the last good state is checkpointed and the error, with the step, the particle and
        the quantity, is raised (collective: every rank fails or succeeds together)."""
        st = self.stepper
        saved = st.save()
        dt = self.dt
        for k in range(self.scene.time.max_halvings + 1):
            try:
                info = st.step(self.t, dt, want_probes=want_probes)
                break
            except StepError as exc:
                st.restore(saved)
                cause = exc.cause or type(exc).__name__
                where = f"; {exc.where}" if exc.where else ""
                if k == self.scene.time.max_halvings:
                    self.write_checkpoint()
                    halv = f" after {k} halvings of dt (to {dt:.3g} s)" if k else ""
                    msg = (f"step {self.step_no + 1} at t = {self.t:.6g} s failed{halv}: {exc}{where}; "
                           f"the last good state is in {os.path.join(self.out, CHECKPOINT)}")
                    raise type(exc)(msg, cause=exc.cause, where=exc.where) from None
                self.retries[cause] = self.retries.get(cause, 0) + 1
                self.log.warning(f"step {self.step_no + 1} at t = {self.t:.6g} s: {cause} failed "
                                 f"({str(exc).split(';')[0]}){where}; retrying with dt = {dt / 2:.3g} s")
                dt *= 0.5
        self.dt = dt
        if k > 0 or self.dt_cap < math.inf:
            self.dt_cap = dt if k > 0 else 2 * dt    # after a retry the step grows back by 2 per step
        return info

    @staticmethod
    def _next(current, interval):
        return current + interval if interval > 0 else math.inf

    def _finish(self):
        if self.probes:
            self.probes.close()
        write_summary(self.comm, self.out, self.summary())
        self.stepper.destroy()
        self.lock.release()

    def probe_frequencies(self):
        """{pressure probe: dominant frequency, Hz} over t >= output.spectrum_after, from the
        probe files (rank 0 only; {} elsewhere).  Never raises: a failure is logged."""
        names = [p.name for p in self.scene.probes if p.kind == "pressure"]
        if self.comm.rank != 0 or self.probes is None or not names:
            return {}
        try:
            from .io.probes import read_probes
            t, cols = read_probes(self.out)
            return dominant_frequencies(t, cols, names, after=self.scene.output.spectrum_after)
        except Exception as exc:   # the summary must still be written
            self.log.warning(f"dominant probe frequencies not computed: {type(exc).__name__}: {exc}")
            return {}

    def _pocket_summary(self):
        """The pocket model's events (counts by kind) and the pockets at the end; None when
        the model is off."""
        pk = self.stepper.models.pockets
        if pk is None:
            return None
        return {"events": dict(sorted(self.pocket_counts.items())), "live": pk.live(),
                "slots": self.scene.output.pocket_slots}

    def summary(self):
        st = self.stepper
        steps = int(st.stats.get("steps", 0))
        phase_s = {k: float(v) for k, v in st.timers.s.items()}
        phase_s["io"] = self.io_s
        return {
            "scene": self.scene.scene.name, "scene_hash": self.hash, "version": __version__,
            "ranks": self.comm.size,
            "particles": {k: int(v) for k, v in self.counts.items()}, "steps": self.step_no,
            "steps_this_run": self.step_no - self.step0, "time": self.t,
            "end": self.scene.time.end,
            "wall_s": self.wall_s(), "wall_s_this_run": time.perf_counter() - self.t_wall0,
            "phase_s": phase_s,
            "physics": st.models.report(),
            "ksp": {"type": st.solver.ksp_type, "pc": st.solver.pc_type,
                    "its_mean": (st.stats["its_sum"] / steps) if steps else 0.0,
                    "its_max": int(st.stats.get("its_max", 0)),
                    "its_total": int(st.stats.get("its_sum", 0)), "solves": steps,
                    "amg_reused": int(st.stats.get("pc_reused", 0)),
                    "retries": int(st.stats.get("retries", 0)),
                    "fallbacks": {k[len("fallback_"):]: int(v) for k, v in st.stats.items()
                                  if k.startswith("fallback_")}},
            "step_retries": {"total": int(sum(self.retries.values())),
                             **{k: int(v) for k, v in sorted(self.retries.items())}},
            "status": self.status, "signal": self.signal,
            "restarted_from": self.restarted_from,
            "dominant_frequency_hz": self.probe_frequencies(),
            "energy": self.energy_summary(),
            "pockets": self._pocket_summary(),
            "spectrum_after": self.scene.output.spectrum_after,
            "exit_code_meaning": EXIT_CODES,
        }


    def energy_summary(self):
        """The energy budget at the start and now, per phase, and the ledger of what each
        sub-operation of the steps did to it, J per unit width (collective)."""
        final, ledger = self.stepper.energy()
        wall = ledger.pop("wall_work", 0.0)
        return {"initial": self.energy0, "final": final, "ledger": ledger, "wall_work": wall,
                "change": final["all"]["total"] - self.energy0["all"]["total"],
                "units": "J per unit width; potential energy -m g.x from the tank frame's origin"}


MIN_SPECTRUM_SAMPLES = 16


def dominant_frequencies(t, cols, names, after=0.0, min_samples=MIN_SPECTRUM_SAMPLES, pad=4):
    """Dominant frequency, Hz, of each probe history ``cols[name]`` over ``t >= after`` (s).

    Uses :mod:`cpmpar.post.spectrum`: uneven samples are resampled onto a uniform grid,
    then the mean is removed, a Hann window applied, and the largest peak above 0 Hz taken,
    refined by a parabola.  Non-finite samples are dropped.  A probe with fewer than
    ``min_samples`` samples is left out.  A constant history has no dominant frequency:
    None.  Returns ``{name: float or None}``.
    """
    from .post.spectrum import dominant, power_spectrum, uniform
    t = np.asarray(t, dtype=float)
    out = {}
    for name in names:
        if name not in cols:
            continue
        y = np.asarray(cols[name], dtype=float)
        keep = (t >= after) & np.isfinite(y) & np.isfinite(t)
        if np.count_nonzero(keep) < min_samples:
            continue
        tk, yk = t[keep], y[keep]
        if np.ptp(yk) == 0.0:
            out[name] = None
            continue
        tu, yu, dt = uniform(tk, yk)
        freq, power = power_spectrum(yu, dt, pad)
        f0 = dominant(freq, power)
        out[name] = f0 if math.isfinite(f0) else None
    return out


def _to_json(a):
    """Array to JSON: float arrays as nested lists of repr strings (exact, +-inf allowed)."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        return {"float": np.vectorize(repr, otypes=[object])(a).tolist() if a.size else [],
                "shape": list(a.shape)}
    return a.tolist()


def _from_json(v):
    if isinstance(v, dict) and "float" in v:
        return np.array(np.vectorize(float, otypes=[float])(np.array(v["float"], dtype=object))
                        if v["shape"] and np.prod(v["shape"]) else np.zeros(v["shape"]),
                        dtype=float).reshape(v["shape"])
    return np.asarray(v)


def _hms(s):
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
