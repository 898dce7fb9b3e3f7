"""Scene files: TOML parsed into typed, frozen dataclasses, with every default in one place.

A scene is validated completely before any work is done.  Every problem raises
:class:`cpmpar.errors.SceneError`, whose one-line message names the key, the value and what
would be valid (with the nearest valid key for a misspelt one).  The schema is documented in
docs/scenes.md; :data:`SCHEMA` below is its single source of defaults.

No MPI, no files other than the scene itself (and a motion table it names).
"""
import difflib
import math
import os
import tomllib
import dataclasses
from dataclasses import dataclass, replace
from typing import Optional

from .errors import SceneError
from .polygon import point_in_polygon, polygon_area, segments_cross


# ---------------------------------------------------------------------------------------
# the schema: section -> key -> (type, default, constraint, doc)
REQUIRED = object()


class F:
    """One scene key: expected type, default (REQUIRED if none), constraint and doc."""

    def __init__(self, typ, default, check=None, doc=""):
        self.typ, self.default, self.check, self.doc = typ, default, check, doc


def _pos(v):
    return None if v > 0 else "must be > 0"


def _nonneg(v):
    return None if v >= 0 else "must be >= 0"


def _frac(v):
    return None if 0 < v <= 1 else "must be in (0, 1]"


def _choice(*opts):
    def chk(v):
        return None if v in opts else f"must be one of {', '.join(repr(o) for o in opts)}"
    chk.options = opts
    return chk


NUM = "number"
INT = "integer"
BOOL = "boolean"
STR = "string"
VEC = "vector"        # list of dim numbers
POINTS = "points"     # list of [x, y] pairs
OPTNUM = "optional number"

SCHEMA = {
    "scene": {
        "name": F(STR, REQUIRED, doc="scene name, used in outputs"),
        "dim": F(INT, 2, _choice(2), doc="spatial dimension (2)"),
        "spacing": F(NUM, REQUIRED, _pos, doc="initial particle distance l0, m"),
        "description": F(STR, "", doc="free text"),
    },
    "time": {
        "end": F(NUM, REQUIRED, _pos, doc="end time, s"),
        "dt": F(OPTNUM, None, _pos, doc="fixed time step, s (give dt or cfl)"),
        "cfl": F(OPTNUM, None, _frac, doc="CFL number for an automatic step"),
        "dt_max": F(OPTNUM, None, _pos, doc="largest automatic step, s (default cfl l0 / sqrt(2 g H), H the height span of the fluid regions)"),
        "dt_min": F(NUM, 1e-8, _pos, doc="an automatic step below this stops the run, s"),
        "accel_limit": F(BOOL, False, doc="also limit the automatic step by 2 cfl sqrt(l0/|a|max)"),
        "cfl_max": F(NUM, 0.5, lambda v: None if 0 < v <= 2 else "must be in (0, 2]",
                     doc="a step in which a fluid particle moves more than this many spacings fails "
                         "(and is retried with half the step)"),
        "max_halvings": F(INT, 4, lambda v: None if 0 <= v <= 20 else "must be in [0, 20]",
                          doc="a failed step (pressure solve, non-finite value, cfl_max) is retried "
                              "with dt/2 up to this many times, then the run stops (0: at once)"),
    },
    "physics": {
        "gravity": F(VEC, [0.0, -9.81], doc="gravitational acceleration, m/s^2"),
        "viscosity": F(BOOL, True, doc="include the viscous term"),
        "p_atm": F(NUM, 101325.0, _pos, doc="atmospheric (gauge zero) pressure, Pa absolute"),
        "air": F(STR, "auto", _choice("auto", "none", "pockets", "particles"),
                 doc="the air model: particles (the [[fluid]] regions of air are two-phase CPM "
                     "particles), pockets (no air particles: every void closed by water and walls "
                     "is a pocket whose pressure follows p = p0 (V0/V)^gamma from its measured "
                     "volume, the air regions are the pockets at set-up; docs/two_phase.md), or none "
                     "(every free surface at p_atm, air regions left empty); auto: particles when a "
                     "[[fluid]] region holds air (phase air or compressible), else pockets when the "
                     "fluid leaves part of the tank empty, else none"),
        "vents": F(POINTS, None, doc="with the pocket air model, points (tank frame, m) of the vented "
                                     "air: every void that holds one is atmosphere (p_atm); not given: "
                                     "the largest void at set-up that holds no air region is"),
    },
    "phase": {  # per [phase.<name>] table
        "density": F(NUM, REQUIRED, _pos, doc="reference density, kg/m^3"),
        "viscosity": F(NUM, 0.0, _nonneg, doc="dynamic viscosity, Pa s"),
        "behaviour": F(STR, "incompressible", _choice("incompressible", "compressible"),
                       doc="incompressible, or compressible (polytropic gas, seed Eq. 5)"),
        "gamma": F(NUM, 1.4, _pos, doc="polytropic exponent (1.4 adiabatic air, 1 isothermal)"),
        "p0": F(OPTNUM, None, _pos, doc="initial absolute pressure of compressible regions, Pa "
                                           "(default p_atm)"),
    },
    "numerics": {
        "radius": F(NUM, 2.1, lambda v: None if 2.1 <= v <= 5 else "must be in [2.1, 5]",
                    doc="stencil radius r_e / l0 (at least the number-density radius, 2.1)"),
        "radius_max": F(NUM, 3.1, lambda v: None if 1.2 <= v <= 6 else "must be in [1.2, 6]",
                        doc="enlarged radius of the adaptive stencil, r_max / l0"),
        "weight": F(STR, "quadratic", _choice("quadratic", "mps", "uniform"),
                    doc="least-squares weight (does not smooth)"),
        "pair_density": F(STR, "hybrid", _choice("hybrid", "segment"),
                          doc="two-phase pair density: nearest cross-phase pairs at the mean and farther ones "
                              "at the fitted interface line (hybrid), or all at the line (segment); "
                              "seed.pair_density = true for the seed's mean"),
        "source": F(STR, "mixed", _choice("mixed", "divergence"),
                    doc="PPE source of the incompressible fluid: velocity divergence plus a small "
                        "number-density feedback (mixed), or the divergence alone; "
                        "seed.source = true for the seed's number-density source (Eq. 3)"),
        "source_expansion": F(STR, "on", _choice("on", "off"),
                              doc="the mixed source's density term also corrects expansion in "
                                  "water rows with no free-surface row, compressible particle or "
                                  "other phase in their stencil (off: compression only, and the "
                                  "volume drifts up)"),
        "surface_diagonal": F(NUM, 0.0, lambda v: None if -1 <= v < 1 else "must be in [-1, 1)",
                              doc="rows whose Laplacian diagonal share, sum_j c_ij / sum_j |c_ij|, is at "
                                  "most this are surface: a wrong-signed diagonal turns a compression "
                                  "into a suction (-1: off)"),
        "surface_offset": F(BOOL, True, doc="free-surface rows backed by interior fluid carry the "
                                            "pressure l0/2 under the surface, -(l0/2) n.grad p^n "
                                            "between 0 and the hydrostatic head (the surface lies "
                                            "l0/2 beyond the particle); false: p = 0"),
        "interface_gradient": F(STR, "pair", _choice("pair", "same_phase"),
                                doc="grad p / rho at particles next to another phase: the pair-density form of seed Eq. 4 over all neighbours, or from same-phase neighbours only (one-sided; unstable on disordered interfaces)"),
        "shifting": F(BOOL, True, doc="particle shifting for regularity (tangential at and next "
                                      "to the free surface)"),
        "stabilisation": F(BOOL, True, doc="dynamic stabilisation: approaching pairs of "
                                           "fluid particles closer than 0.8 l0 (compressed air: 0.8 "
                                           "times its local spacing) lose their approach velocity "
                                           "(pairwise, antisymmetric, dissipative)"),
        "source_position": F(BOOL, True, doc="the mixed source's density term corrects the positions "
                                             "only (a second solve with the same matrix, "
                                             "x -= dt^2 grad q / rho), so the volume feedback does no "
                                             "work on the flow; false: one solve with both terms. "
                                             "Applied only in scenes without compressible air"),
        "collision": F(BOOL, True, doc="push apart pairs closer than half a spacing"),
        "wall_clearance": F(NUM, 0.35, lambda v: None if 0 <= v < 0.5 else "must be in [0, 0.5)",
                            doc="fluid kept this far (fraction of l0) inside the walls (0: off)"),
        "wall_ghosts": F(STR, "shared", _choice("shared", "per_phase"),
                         doc="wall particles at a water/air contact line: one ghost pressure for both phases (shared), or a second one for the other phase so each fluid row sees its own phase's ghost (per_phase; two phases)"),
    },
    "seed": {
        "pair_density": F(BOOL, False, doc="the seed's arithmetic-mean pair density (Eqs. 4-5) instead of "
                                           "numerics.pair_density"),
        "source": F(BOOL, False, doc="the seed's number-density PPE source (Eq. 3) instead of numerics.source"),
        "linearisation": F(BOOL, False, doc="compressible PPE (Eq. 5) linearised about the initial state "
                                            "(rho_a0, p_a0) as in the seed, instead of the current state "
                                            "(rho^n, p^n)"),
        "air_density": F(BOOL, False, doc="rho* of compressible air from the slow-slope number density of the "
                                          "predicted positions, as in the seed, instead of "
                                          "rho^n (1 - dt div u*)"),
    },
    "solver": {
        "rtol": F(NUM, 1e-8, _frac, doc="KSP relative tolerance"),
        "atol": F(NUM, 1e-50, _nonneg, doc="KSP absolute tolerance"),
        "max_it": F(INT, 200, _pos, doc="KSP iteration limit"),
        "retry_max_it": F(INT, 300, _nonneg,
                          doc="iteration budget of each stage of the fallback chain after a solve that "
                              "did not converge within max_it: BiCGStab with a fresh AMG hierarchy, then "
                              "FGMRES with a classical (Falgout) one, each from the initial guess "
                              "(cpmpar.linear.FALLBACKS; -ppe_fallback_direct adds a MUMPS LU; "
                              "0: fail at once)"),
        "ksp_type": F(STR, "fgmres", doc="default Krylov method (-ppe_ksp_type wins)"),
        "pc_type": F(STR, "hypre", doc="default preconditioner (-ppe_pc_type wins)"),
        "reuse_pc": F(INT, 10, _nonneg, doc="re-use the AMG hierarchy for up to this many steps, while every rank's rows hold the same particles and a solve takes at most 2 iterations more than the one that built it (0: rebuild every step)"),
    },
    "parallel": {
        "decomposition": F(STR, "rcb", _choice("rcb", "slabs"), doc="recursive bisection or slabs"),
        "rebalance": F(NUM, 0.1, _pos, doc="rebalance when max/mean - 1 exceeds this"),
    },
    "motion": {
        "type": F(STR, "none", _choice("none", "roll", "sway", "table"), doc="prescribed tank motion"),
        "pivot": F(VEC, [0.0, 0.0], doc="roll axis position in the tank frame, m"),
        "amplitude": F(NUM, 0.0, doc="roll amplitude (degrees) or sway amplitude (m)"),
        "period": F(OPTNUM, None, _pos, doc="excitation period, s (or give omega)"),
        "omega": F(OPTNUM, None, _pos, doc="excitation angular frequency, rad/s"),
        "phase": F(NUM, 0.0, doc="phase angle, degrees"),
        "ramp": F(NUM, 0.0, _nonneg, doc="smooth ramp-up time, s"),
        "direction": F(VEC, [1.0, 0.0], doc="sway direction"),
        "file": F(STR, "", doc="table: CSV of time, angle (deg, roll) or displacement (m, sway)"),
        "table_of": F(STR, "roll", _choice("roll", "sway"), doc="what the table column holds"),
    },
    "output": {
        "dir": F(STR, "", doc="output directory (default out/<name>)"),
        "fields_every": F(NUM, 0.0, _nonneg, doc="field snapshot interval, s (0: start and end only)"),
        "probes_every": F(NUM, 0.0, _nonneg, doc="probe interval, s (0: every step)"),
        "checkpoint_every": F(NUM, 0.0, _nonneg, doc="checkpoint interval in sim time, s (0: off)"),
        "checkpoint_wall": F(NUM, 0.0, _nonneg, doc="checkpoint interval in wall time, s (0: off)"),
        "progress_every": F(NUM, 5.0, _nonneg, doc="progress line interval, wall s"),
        "spectrum_after": F(NUM, 0.0, _nonneg, doc="summary.json records each pressure probe's dominant frequency over t >= this, s"),
        "pocket_slots": F(INT, 2, lambda v: None if 0 <= v <= 50 else "must be in [0, 50]",
                          doc="with the pocket air model, the probe files get the volume (m^2) and "
                              "gauge pressure (Pa) of this many pockets as columns pocket<k>_V and "
                              "pocket<k>_p, k = 1..slots (both 0 while a slot is free; 0 slots: no columns)"),
    },
    "wall": {  # [[wall]] array
        "polygon": F(POINTS, REQUIRED, doc="inner boundary of the tank, closed polygon, m"),
        "slip": F(BOOL, False, doc="free-slip (true) or no-slip (false) wall"),
    },
    "fluid": {  # [[fluid]] array
        "phase": F(STR, REQUIRED, doc="a phase name from [phase.*]"),
        "box": F(POINTS, None, doc="[[x0, y0], [x1, y1]], m"),
        "polygon": F(POINTS, None, doc="closed polygon, m"),
        "velocity": F(VEC, [0.0, 0.0], doc="initial velocity, m/s"),
        "behaviour": F(STR, "", _choice("", "incompressible", "compressible"),
                       doc="override the phase's behaviour for this region"),
        "surface_amplitude": F(NUM, 0.0, doc="box top raised by A cos(mode pi (x - x0) / width), m; the columns are stretched to it"),
        "surface_mode": F(INT, 1, _pos, doc="mode of the initial surface perturbation"),
        "jitter": F(NUM, 0.0, lambda v: None if 0 <= v <= 0.3 else "must be in [0, 0.3]",
                    doc="random initial displacement, fraction of l0 (reproducible)"),
        "overlay": F(BOOL, False, doc="paint this region over the earlier ones where they overlap "
                                      "(e.g. an air pocket carved out of water); otherwise an "
                                      "overlap is an error"),
    },
    "probe": {  # [[probe]] array
        "name": F(STR, REQUIRED, doc="probe name (dataset and column name)"),
        "at": F(VEC, REQUIRED, doc="position in the tank frame, m (elevation: x and base y)"),
        "kind": F(STR, "pressure", _choice("pressure", "elevation"),
                  doc="gauge pressure (Pa) or free-surface elevation (m)"),
    },
}

# keys of earlier versions: an experiment that was measured and not adopted, or a tuning
# constant that no scene or study sets (now a named constant of its model's module)
REMOVED = {
    "numerics.tension_floor": "an experiment that was not adopted (docs/validation.md, dam break)",
    "numerics.gradient_min": "the minimum-pressure gradient pushed surface particles out and fed "
                             "splashes; numerics.stabilisation now keeps particles apart "
                             "(docs/free_surface.md)",
    "numerics.surface_positivity": "an experiment that was not adopted (docs/two_phase.md)",
    "numerics.surface_scan": "an experiment that was not adopted (the umbrella scan)",
    "numerics.shift_floor": "an experiment that was not adopted",
    "numerics.surface_gradient": "surface rows always take the linear fit",
    "numerics.linearisation": "the seed's initial-state form is seed.linearisation = true",
    "numerics.air_density": "the seed's number-density form is seed.air_density = true",
    "numerics.cond_tol": "now the constant cpmpar.operators.COND_TOL",
    "numerics.density_radius": "now the constant cpmpar.physics.density.RADIUS",
    "numerics.surface_asym": "now the constant cpmpar.physics.free_surface.ASYM",
    "numerics.surface_beta": "now the constant cpmpar.physics.free_surface.BETA",
    "numerics.surface_enlarged": "rows that need the enlarged radius are always surface rows",
    "numerics.source_mix": "now the constant cpmpar.physics.ppe_source.MIX",
    "numerics.shift_coef": "now the constant cpmpar.physics.shifting.COEF",
    "numerics.collision_distance": "now the constant cpmpar.physics.collision.DISTANCE",
    "numerics.dummy_layers": "the boundary layers always reach a full stencil",
}
# values of earlier versions that moved into [seed]
MOVED_VALUES = {
    ("numerics.pair_density", "arithmetic"): "seed.pair_density = true",
    ("numerics.source", "density"): "seed.source = true",
}
# values of earlier versions that are now the only behaviour
ALWAYS_VALUES = {
    ("numerics.source_expansion", "auto"): "on in every scene now (the position correction keeps "
                                           "the feedback from doing work): give \"on\" or drop the key",
}

DEFAULT_PHASES = {
    "water": {"density": 1000.0, "viscosity": 1.0e-3},
    "air": {"density": 1.204, "viscosity": 1.983e-5},
}

ARRAYS = ("wall", "fluid", "probe")
TABLES = ("scene", "time", "physics", "numerics", "seed", "solver", "parallel", "motion", "output")


# ---------------------------------------------------------------------------------------
# dataclasses: one per section, generated from SCHEMA (each key and default written once)
_PYTYPES = {NUM: float, INT: int, BOOL: bool, STR: str, VEC: tuple, POINTS: Optional[tuple],
            OPTNUM: Optional[float]}


def _config_class(name, section, extra=()):
    """A frozen, keyword-only dataclass with one field per key of SCHEMA[section] (its
    default, if any) and the ``extra`` (name, type, field) triples."""
    fields = []
    for key, f in SCHEMA[section].items():
        if f.default is REQUIRED:
            fields.append((key, _PYTYPES[f.typ], dataclasses.field()))
        else:
            d = tuple(f.default) if isinstance(f.default, list) else f.default
            fields.append((key, _PYTYPES[f.typ], dataclasses.field(default=d)))
    cls = dataclasses.make_dataclass(name, fields + list(extra), frozen=True, kw_only=True)
    cls.__module__ = __name__
    cls.__doc__ = f"The [{section}] keys of a scene (see SCHEMA and docs/scenes.md)."
    return cls


SceneInfo = _config_class("SceneInfo", "scene")
TimeCfg = _config_class("TimeCfg", "time")
PhysicsCfg = _config_class("PhysicsCfg", "physics")
Phase = _config_class("Phase", "phase", [("name", str, dataclasses.field())])
NumericsCfg = _config_class("NumericsCfg", "numerics")
SeedCfg = _config_class("SeedCfg", "seed")
SolverCfg = _config_class("SolverCfg", "solver")
ParallelCfg = _config_class("ParallelCfg", "parallel")
# table: ((t...), (value...)) when type == "table", read by the loader
MotionCfg = _config_class("MotionCfg", "motion", [("table", Optional[tuple], dataclasses.field(default=None))])
OutputCfg = _config_class("OutputCfg", "output")
Wall = _config_class("Wall", "wall")
FluidRegion = _config_class("FluidRegion", "fluid")
Probe = _config_class("Probe", "probe")


@dataclass(frozen=True)
class Scene:
    scene: SceneInfo
    time: TimeCfg
    physics: PhysicsCfg
    phases: tuple           # of Phase, in definition order (index = particle phase id)
    numerics: NumericsCfg
    seed: SeedCfg
    solver: SolverCfg
    parallel: ParallelCfg
    motion: MotionCfg
    output: OutputCfg
    walls: tuple
    fluids: tuple
    probes: tuple
    text: str = ""           # the TOML text (stored in outputs and checkpoints)
    path: str = ""

    @property
    def l0(self):
        return self.scene.spacing

    @property
    def dim(self):
        return self.scene.dim

    def phase_index(self, name):
        for i, ph in enumerate(self.phases):
            if ph.name == name:
                return i
        raise KeyError(name)

    @property
    def out_dir(self):
        return self.output.dir or os.path.join("out", self.scene.name)


# ---------------------------------------------------------------------------------------
# parsing helpers
def _typename(v):
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(v), type(v).__name__)


def _unknown(section_path, key, valid, value):
    full = f"{section_path}.{key}" if section_path else key
    if full in REMOVED:
        raise SceneError(full, value, "this key was removed", f"{REMOVED[full]}; delete it from the scene")
    near = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    hint = f"did you mean {near[0]!r}?" if near else f"valid keys: {', '.join(sorted(valid))}"
    raise SceneError(f"{section_path}.{key}" if section_path else key, value, "unknown key", hint)


def _convert(path, f, v, dim):
    t = f.typ
    if t in (NUM, OPTNUM):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneError(path, v, f"expected a number, got {_typename(v)}", f.doc or None)
        v = float(v)
        if not math.isfinite(v):
            raise SceneError(path, v, "must be finite")
    elif t == INT:
        if isinstance(v, bool) or not (isinstance(v, int) or (isinstance(v, float) and v.is_integer())):
            raise SceneError(path, v, f"expected an integer, got {_typename(v)}", f.doc or None)
        v = int(v)
    elif t == BOOL:
        if not isinstance(v, bool):
            raise SceneError(path, v, f"expected true or false, got {_typename(v)}")
    elif t == STR:
        if not isinstance(v, str):
            raise SceneError(path, v, f"expected a string, got {_typename(v)}", f.doc or None)
    elif t == VEC:
        if not isinstance(v, list) or not all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                              for a in v):
            raise SceneError(path, v, f"expected a list of {dim} numbers, got {_typename(v)}")
        if len(v) != dim and not (path.endswith(".at") and len(v) in (1, dim)):
            raise SceneError(path, v, f"expected {dim} components, got {len(v)}", f.doc or None)
        v = tuple(float(a) for a in v)
        if not all(math.isfinite(a) for a in v):
            raise SceneError(path, v, "components must be finite")
    elif t == POINTS:
        ok = isinstance(v, list) and all(
            isinstance(p, list) and len(p) == dim and all(
                isinstance(a, (int, float)) and not isinstance(a, bool) for a in p) for p in v)
        if not ok:
            raise SceneError(path, v, "expected a list of [x, y] points",
                             "e.g. [[0.0, 0.0], [1.0, 0.0], [1.0, 0.5], [0.0, 0.5]]")
        v = tuple(tuple(float(a) for a in p) for p in v)
    if f.check is not None and v is not None:
        msg = f.check(v)
        if msg:
            if (path, v) in MOVED_VALUES:
                msg += f" (the seed's form is now {MOVED_VALUES[(path, v)]})"
            if (path, v) in ALWAYS_VALUES:
                msg += f" ({ALWAYS_VALUES[(path, v)]})"
            raise SceneError(path, v, msg, f.doc or None)
    return v


def _table(path, raw, spec, dim, src):
    if not isinstance(raw, dict):
        raise SceneError(path, raw, f"expected a table, got {_typename(raw)}")
    for k, v in raw.items():
        if k not in spec:
            _unknown(path, k, spec, v)
    out = {}
    for k, f in spec.items():
        p = f"{path}.{k}"
        if k in raw:
            out[k] = _convert(p, f, raw[k], dim)
        elif f.default is REQUIRED:
            raise SceneError(p, "(missing)", "required key is missing", f.doc or None)
        else:
            d = f.default
            out[k] = tuple(d) if isinstance(d, list) else d
    return out


# ---------------------------------------------------------------------------------------
def load(path, overrides=()):
    """Read and validate a scene file.  ``overrides`` are 'section.key=value' strings
    (values in TOML syntax, bare words taken as strings), applied before validation."""
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8")
    except FileNotFoundError:
        raise SceneError("scene", path, "file not found", "give the path of a .toml scene file")
    except UnicodeDecodeError:
        raise SceneError("scene", path, "not UTF-8 text", "a scene is a TOML text file")
    return loads(text, overrides=overrides, path=path)


def _apply_override(raw, item):
    if "=" not in item:
        raise SceneError("--set", item, "expected section.key=value", "e.g. --set time.end=0.5")
    key, val = item.split("=", 1)
    key = key.strip()
    try:
        parsed = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = val.strip()
    parts = key.split(".")
    if len(parts) < 2:
        raise SceneError("--set", item, "expected section.key=value", "e.g. --set time.end=0.5")
    node = raw
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            try:
                node = node[int(part)]
            except (ValueError, IndexError):
                raise SceneError("--set", item, f"no element {part!r}",
                                 f"the list has {len(node)} elements")
            continue
        if part not in node:
            if part in SCHEMA or (i == 1 and parts[0] == "phase"):
                node[part] = {}
            else:
                near = difflib.get_close_matches(part, list(SCHEMA), n=1, cutoff=0.5)
                raise SceneError("--set", item, f"unknown section {part!r}",
                                 f"did you mean {near[0]!r}?" if near else
                                 f"valid sections: {', '.join(SCHEMA)}")
        node = node[part]
    node[parts[-1]] = parsed
    # a step given on the command line replaces the scene's other kind of step
    if parts[0] == "time" and len(parts) == 2 and parts[1] in ("dt", "cfl") and isinstance(node, dict):
        node.pop("cfl" if parts[1] == "dt" else "dt", None)


def loads(text, overrides=(), path="<scene>"):
    """Validate scene TOML text; see :func:`load`."""
    src = os.path.basename(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("scene", src, f"TOML syntax error: {exc}", "see docs/scenes.md")
    for item in overrides:
        _apply_override(raw, item)
    try:
        return _build(raw, text, path)
    except SceneError as exc:
        if exc.source is None:
            raise SceneError(exc.key, exc.value, exc.problem, exc.valid, source=src) from None
        raise


def _build(raw, text, path):
    valid_top = set(TABLES) | set(ARRAYS) | {"phase"}
    for k, v in raw.items():
        if k not in valid_top:
            _unknown("", k, valid_top, v if not isinstance(v, (dict, list)) else "{...}")
    for k in ARRAYS:
        if k in raw and not (isinstance(raw[k], list) and all(isinstance(e, dict) for e in raw[k])):
            raise SceneError(k, "...", f"expected an array of tables ([[{k}]])")
    for k in TABLES:
        if k in raw and not isinstance(raw[k], dict):
            raise SceneError(k, raw[k], f"expected a table ([{k}])")

    s = _table("scene", raw.get("scene", {}) if "scene" in raw else _missing("scene"),
               SCHEMA["scene"], 2, path)
    dim = s["dim"]
    info = SceneInfo(**s)
    l0 = info.spacing
    time = TimeCfg(**_table("time", raw["time"] if "time" in raw else _missing("time"), SCHEMA["time"], dim, path))
    physics = PhysicsCfg(**_table("physics", raw.get("physics", {}), SCHEMA["physics"], dim, path))
    numerics = NumericsCfg(**_table("numerics", raw.get("numerics", {}), SCHEMA["numerics"], dim, path))
    seed = SeedCfg(**_table("seed", raw.get("seed", {}), SCHEMA["seed"], dim, path))
    solver = SolverCfg(**_table("solver", raw.get("solver", {}), SCHEMA["solver"], dim, path))
    parallel = ParallelCfg(**_table("parallel", raw.get("parallel", {}), SCHEMA["parallel"], dim, path))
    motion_d = _table("motion", raw.get("motion", {}), SCHEMA["motion"], dim, path)
    output = OutputCfg(**_table("output", raw.get("output", {}), SCHEMA["output"], dim, path))

    # time step: exactly one of dt and cfl
    if (time.dt is None) == (time.cfl is None):
        both = time.dt is not None
        raise SceneError("time.dt, time.cfl" if both else "time.dt",
                         (time.dt, time.cfl) if both else "(missing)",
                         "give exactly one of time.dt and time.cfl",
                         "dt = 5e-4 for a fixed step, or cfl = 0.2 for an automatic one")
    if time.dt is not None and time.dt > time.end:
        raise SceneError("time.dt", time.dt, f"larger than time.end = {time.end}",
                         "use a step smaller than the end time")
    if numerics.radius_max < numerics.radius:
        raise SceneError("numerics.radius_max", numerics.radius_max,
                         f"must be >= numerics.radius = {numerics.radius}")

    # phases: defaults for water and air, overridden or extended by [phase.*]
    rawph = raw.get("phase", {})
    if not isinstance(rawph, dict):
        raise SceneError("phase", rawph, "expected tables [phase.<name>]")
    names = list(DEFAULT_PHASES)
    for n in rawph:
        if n not in names:
            names.append(n)
    phases = []
    for n in names:
        base = dict(DEFAULT_PHASES.get(n, {}))
        given = rawph.get(n, {})
        if not isinstance(given, dict):
            raise SceneError(f"phase.{n}", given, "expected a table [phase.<name>]")
        for k, v in given.items():
            if k not in SCHEMA["phase"]:
                _unknown(f"phase.{n}", k, SCHEMA["phase"], v)
        base.update(given)
        d = _table(f"phase.{n}", base, SCHEMA["phase"], dim, path)
        phases.append(Phase(name=n, **d))

    # walls
    walls = []
    for i, w in enumerate(raw.get("wall", [])):
        d = _table(f"wall[{i}]", w, SCHEMA["wall"], dim, path)
        d["polygon"] = _polygon(f"wall[{i}].polygon", d["polygon"], l0)
        walls.append(Wall(**d))
    if not walls:
        raise SceneError("wall", "(missing)", "a scene needs at least one [[wall]] polygon",
                         "e.g. [[wall]] polygon = [[0,0],[1,0],[1,0.5],[0,0.5]]")
    if len(walls) > 1:
        raise SceneError("wall", f"{len(walls)} polygons", "only one tank polygon is supported",
                         "describe the whole container as one polygon")

    # fluid regions
    fluids = []
    pnames = [p.name for p in phases]
    for i, fr in enumerate(raw.get("fluid", [])):
        d = _table(f"fluid[{i}]", fr, SCHEMA["fluid"], dim, path)
        if d["phase"] not in pnames:
            near = difflib.get_close_matches(d["phase"], pnames, n=1)
            raise SceneError(f"fluid[{i}].phase", d["phase"], "unknown phase",
                             (f"did you mean {near[0]!r}? " if near else "") +
                             f"defined phases: {', '.join(pnames)}")
        if (d["box"] is None) == (d["polygon"] is None):
            both = d["box"] is not None
            raise SceneError(f"fluid[{i}].box, fluid[{i}].polygon" if both else f"fluid[{i}].box",
                             "(both given)" if both else "(missing)",
                             "give exactly one of box and polygon",
                             "box = [[x0, y0], [x1, y1]] or polygon = [[x, y], ...]")
        if d["box"] is not None:
            b = d["box"]
            if len(b) != 2 or not all(b[1][k] > b[0][k] for k in range(dim)):
                raise SceneError(f"fluid[{i}].box", [list(p) for p in b],
                                 "expected [[x0, y0], [x1, y1]] with x1 > x0 and y1 > y0")
        else:
            d["polygon"] = _polygon(f"fluid[{i}].polygon", d["polygon"], l0)
        fluids.append(FluidRegion(**d))
    if not fluids:
        raise SceneError("fluid", "(missing)", "a scene needs at least one [[fluid]] region",
                         "e.g. [[fluid]] phase = \"water\", box = [[x0, y0], [x1, y1]]")

    # fluid inside the tank
    tank = walls[0].polygon
    for i, fr in enumerate(fluids):
        pts = _region_outline(fr)
        for p in pts:
            if not point_in_polygon(p, tank, tol=0.5 * l0):
                raise SceneError(f"fluid[{i}].{'box' if fr.box else 'polygon'}",
                                 [list(q) for q in (fr.box or fr.polygon)],
                                 f"point {list(p)} lies outside the tank (wall[0].polygon)",
                                 "keep fluid regions inside the wall polygon")

    # probes
    probes = []
    seen = {}
    for i, pr in enumerate(raw.get("probe", [])):
        d = _table(f"probe[{i}]", pr, SCHEMA["probe"], dim, path)
        nm = d["name"]
        if nm in seen:
            raise SceneError(f"probe[{i}].name", nm, f"duplicate probe name (also probe[{seen[nm]}])",
                             "give every probe a different name")
        if nm == "time":
            raise SceneError(f"probe[{i}].name", nm, "reserved name (the time column)",
                             "choose another name")
        if not nm.replace("_", "").isalnum():
            raise SceneError(f"probe[{i}].name", nm, "not a valid probe name",
                             "use letters, digits and underscores only")
        seen[nm] = i
        at = d["at"]
        if d["kind"] == "elevation" and len(at) == 1:
            ys = [p[1] for p in tank]
            at = (at[0], min(ys))
            d["at"] = at
        if len(at) != dim:
            raise SceneError(f"probe[{i}].at", list(at), f"expected {dim} components")
        if not point_in_polygon(at, tank, tol=0.5 * l0):
            raise SceneError(f"probe[{i}].at", list(at), "outside the domain (wall[0].polygon)",
                             "place probes inside the tank or on its wall")
        probes.append(Probe(**d))

    # motion
    motion = _motion(motion_d, dim, path)

    # compressible phases need a gas law; gravity size
    if len(physics.gravity) != dim:
        raise SceneError("physics.gravity", list(physics.gravity), f"expected {dim} components")

    sc = Scene(scene=info, time=time, physics=physics, phases=tuple(phases), numerics=numerics,
               seed=seed, solver=solver, parallel=parallel, motion=motion, output=output,
               walls=tuple(walls), fluids=tuple(fluids), probes=tuple(probes), text=text,
               path=os.path.abspath(path) if path and not path.startswith("<") else "")
    _check_layout(sc)
    _check_air(sc)
    return sc


MIN_CHANNEL = 3.0   # the narrowest no-slip passage, in spacings: a stencil needs 3 particles across


def _check_layout(sc):
    """Checks on the particle lattice: overlapping fluid regions (unless the later one sets
    overlay), and passages of a no-slip tank narrower than MIN_CHANNEL spacings (free-slip
    walls carry a plug flow with fewer, as the piston's two-particle tube)."""
    from . import geometry
    for k, j, n in geometry.overlaps(sc):
        fr = sc.fluids[k]
        if not fr.overlay:
            what = "box" if fr.box is not None else "polygon"
            raise SceneError(f"fluid[{k}].{what}", [list(p) for p in (fr.box or fr.polygon)],
                             f"overlaps fluid[{j}] ({n} lattice points lie in both)",
                             f"move it, or set fluid[{k}].overlay = true to paint it over the earlier regions")
    if not sc.walls[0].slip:
        hit = geometry.narrow_passage(sc, MIN_CHANNEL * sc.l0)
        if hit is not None:
            w, (x, y) = hit
            raise SceneError("wall[0].polygon", "...",
                             f"a passage near ({x:.4g}, {y:.4g}) m is {w:.3g} m wide, narrower than "
                             f"{MIN_CHANNEL:g} l0 = {MIN_CHANNEL * sc.l0:.3g} m",
                             "a no-slip channel needs at least 3 particles across: widen it, "
                             "refine scene.spacing, or make the wall free-slip")


def _check_air(sc):
    """Contradictions of the air model (physics.air) with the air regions, on the lattice:
    compressible air particles next to the open, unsimulated air (the gas law in a region
    open to the atmosphere); with pockets, an air region that water and walls do not close,
    that is incompressible, or that is smaller than a pocket can be; pocket probe columns
    that clash with a probe's name."""
    from . import geometry
    from .physics.pockets import FORM_AREA
    air = sc.physics.air
    gas = geometry.gas_regions(sc)
    if not gas and air != "pockets":
        if sc.physics.vents and air == "auto":
            _check_vents(sc, geometry.voids(sc))
        _check_pocket_names(sc)
        return

    def where(k):
        fr = sc.fluids[k]
        return f"fluid[{k}].{'box' if fr.box is not None else 'polygon'}", [list(p) for p in (fr.box or fr.polygon)]

    vs = geometry.voids(sc)
    if geometry.air_particles(sc):
        for v in vs:
            if v["border"] is not None:
                # the compressible region whose particles touch this void
                x, y = v["border"]
                ks = [k for k in gas if _behaviour(sc, sc.fluids[k]) == "compressible"]
                key, val = where(ks[0]) if len(ks) == 1 else ("physics.air", air)
                raise SceneError(key, val,
                                 f"compressible air particles border the open, unsimulated air at "
                                 f"({x:.4g}, {y:.4g}) m: the gas law needs air closed by water and walls",
                                 "extend the air region to the walls and the water, make it "
                                 "incompressible, or set physics.air = \"pockets\"")
        _check_pocket_names(sc)
        return
    if sc.physics.vents and air != "particles":
        _check_vents(sc, vs)
    if air == "pockets":
        for k in gas:
            if _behaviour(sc, sc.fluids[k]) != "compressible":
                key, val = where(k)
                raise SceneError(key, val,
                                 f"physics.air = \"pockets\" makes this air region a pocket, which "
                                 f"follows the gas law, but phase {sc.fluids[k].phase!r} is incompressible here",
                                 f"set behaviour = \"compressible\" (in the region or [phase.{sc.fluids[k].phase}]), "
                                 f"or physics.air = \"particles\"")
        for v in vs:
            if v["regions"] and v["empty"] > 0:
                key, val = where(v["regions"][0])
                raise SceneError(key, val,
                                 f"physics.air = \"pockets\": this air region is not closed by water "
                                 f"and walls (its void reaches {v['empty']} empty lattice points, e.g. the open air)",
                                 "extend it to the walls and the water, or set physics.air = \"particles\"")
            if v["regions"] and v["area"] < FORM_AREA * sc.l0 ** 2 * (1 - 1e-9):
                key, val = where(v["regions"][0])
                raise SceneError(key, val,
                                 f"physics.air = \"pockets\": this air region holds {v['cells']} lattice "
                                 f"points, less than the smallest pocket ({FORM_AREA:g} l0^2)",
                                 "make it larger or the spacing finer, or set physics.air = \"particles\"")
    _check_pocket_names(sc)


def _check_vents(sc, vs):
    """Each vent point lies in the tank, in a void at set-up, and not in an air region."""
    from . import geometry
    tank = sc.walls[0].polygon
    where = geometry.void_of(sc, sc.physics.vents)
    for i, p in enumerate(sc.physics.vents):
        key = f"physics.vents[{i}]"
        if not point_in_polygon(p, tank):
            raise SceneError(key, list(p), "outside the tank (wall[0].polygon)",
                             "place each vent in the tank's vented air space")
        if where[i] < 0:
            raise SceneError(key, list(p), "lies in the fluid at set-up, not in a void",
                             "place each vent in the tank's vented air space")
        v = vs[where[i]]
        if v["regions"]:
            raise SceneError(key, list(p), f"lies in the air region fluid[{v['regions'][0]}], "
                             "which is a pocket", "place the vent in the open air, or drop the air region")


def _behaviour(sc, fr):
    return fr.behaviour or sc.phases[sc.phase_index(fr.phase)].behaviour


def _check_pocket_names(sc):
    """The pocket probe columns must not clash with a probe's name."""
    if sc.physics.air == "particles" or sc.physics.air == "none":
        return
    names = {f"pocket{k}_{q}" for k in range(1, sc.output.pocket_slots + 1) for q in ("V", "p")}
    for i, pr in enumerate(sc.probes):
        if pr.name in names:
            raise SceneError(f"probe[{i}].name", pr.name, "is the name of a pocket probe column "
                             f"(output.pocket_slots = {sc.output.pocket_slots})",
                             "choose another name, or fewer pocket slots")


def _missing(section):
    req = [k for k, f in SCHEMA[section].items() if f.default is REQUIRED]
    what = f"add a [{section}] table" + (f" with {', '.join(req)}" if req else "")
    if section == "time":
        what += " and one of dt, cfl"
    raise SceneError(f"[{section}]", "(missing)", "required section is missing", what)


def _motion(d, dim, path):
    t = d["type"]
    if t in ("roll", "sway"):
        if (d["period"] is None) == (d["omega"] is None):
            both = d["period"] is not None
            raise SceneError("motion.period, motion.omega" if both else "motion.period",
                             (d["period"], d["omega"]) if both else "(missing)",
                             f"{t} motion needs exactly one of motion.period and motion.omega",
                             "e.g. period = 1.2 (s) or omega = 5.24 (rad/s)")
        if d["period"] is not None:
            d["omega"] = 2 * math.pi / d["period"]
        else:
            d["period"] = 2 * math.pi / d["omega"]
        if t == "roll" and abs(d["amplitude"]) >= 45:
            raise SceneError("motion.amplitude", d["amplitude"], "roll amplitude is in degrees",
                             "use |amplitude| < 45")
    if t == "sway":
        n = math.hypot(*d["direction"])
        if n == 0:
            raise SceneError("motion.direction", list(d["direction"]), "must be a non-zero vector")
    if t == "table":
        if not d["file"]:
            raise SceneError("motion.file", "(missing)", "table motion needs a CSV file",
                             "two columns: time (s), angle (deg) or displacement (m)")
        fn = d["file"]
        if not os.path.isabs(fn) and path and not path.startswith("<"):
            fn = os.path.join(os.path.dirname(os.path.abspath(path)), fn)
        d["table"] = _read_table(fn, d["file"])
    elif d["file"]:
        raise SceneError("motion.file", d["file"], "only used with motion.type = 'table'")
    return MotionCfg(**d)


def _read_table(fn, shown):
    try:
        rows = []
        with open(fn) as fh:
            for ln, line in enumerate(fh, 1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                parts = [p for p in line.replace(";", ",").replace("\t", ",").split(",") if p.strip()]
                try:
                    vals = [float(p) for p in parts]
                except ValueError:
                    if not rows:
                        continue  # a header line
                    raise SceneError("motion.file", shown, f"line {ln}: not two numbers: {line!r}")
                if len(vals) != 2:
                    raise SceneError("motion.file", shown, f"line {ln}: expected 2 columns, got {len(vals)}")
                rows.append(vals)
    except FileNotFoundError:
        raise SceneError("motion.file", shown, "file not found", "path is relative to the scene file")
    if len(rows) < 2:
        raise SceneError("motion.file", shown, "needs at least two rows")
    ts = [r[0] for r in rows]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise SceneError("motion.file", shown, "times must increase strictly")
    return (tuple(ts), tuple(r[1] for r in rows))


# ---------------------------------------------------------------------------------------
# geometry checks of the validation (the polygon functions are in cpmpar.polygon)
def _polygon(key, pts, l0):
    """Validate a polygon: >= 3 vertices, closed (last = first, or implicitly closed), simple,
    non-zero area.  Returns the vertex tuple without a repeated closing vertex,
    counter-clockwise."""
    pts = list(pts)
    if len(pts) >= 2:
        d = math.dist(pts[0], pts[-1])
        if d == 0:
            pts = pts[:-1]
        elif d < 0.5 * l0:
            raise SceneError(key, [list(p) for p in pts],
                             f"unclosed polygon: last vertex {list(pts[-1])} is {d:.3g} m from the "
                             f"first {list(pts[0])}", "repeat the first vertex exactly, or drop the last")
    if len(pts) < 3:
        raise SceneError(key, [list(p) for p in pts], "a polygon needs at least 3 vertices",
                         "list [x, y] vertices in order around the boundary")
    n = len(pts)
    for a in range(n):
        p1, p2 = pts[a], pts[(a + 1) % n]
        if p1 == p2:
            raise SceneError(key, [list(p) for p in pts], f"repeated vertex {list(p1)}",
                             "list each vertex once")
        for b in range(a + 2, n):
            if a == 0 and b == n - 1:
                continue
            if segments_cross(p1, p2, pts[b], pts[(b + 1) % n]):
                raise SceneError(key, [list(p) for p in pts],
                                 f"polygon crosses itself (edges {a} and {b})",
                                 "list the vertices in order around the boundary")
    # after the crossing test, so a symmetric bow tie (signed area 0) is reported as crossing
    area = polygon_area(pts)
    if abs(area) < 1e-14:
        raise SceneError(key, [list(p) for p in pts], "polygon has zero area",
                         "the vertices must not all lie on one line")
    if area < 0:
        pts = pts[::-1]
    return tuple(tuple(p) for p in pts)


def _region_outline(fr):
    if fr.box is not None:
        (x0, y0), (x1, y1) = fr.box
        top = y1 + abs(fr.surface_amplitude)
        return [(x0, y0), (x1, y0), (x1, top), (x0, top)]
    return list(fr.polygon)


def with_overrides(scene, **sections):
    """A copy of ``scene`` with whole sections replaced (used by tests and drivers)."""
    return replace(scene, **sections)


def default_dt_max(scene):
    """The automatic step's cap when time.dt_max is left out: cfl l0 / sqrt(2 g H), s, with H
    the height span of the fluid regions (the free-fall speed from their top to their
    bottom; g = 9.81 m/s^2 in a scene without gravity)."""
    g = math.sqrt(sum(v * v for v in scene.physics.gravity)) or 9.81
    ys = []
    for fr in scene.fluids:
        pts = fr.box if fr.box is not None else fr.polygon
        ys += [p[1] for p in pts]
    H = max(max(ys) - min(ys), scene.l0)
    return scene.time.cfl * scene.l0 / math.sqrt(2 * g * H)
