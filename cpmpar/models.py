"""Which physics a scene calls for: the models of the time step, chosen once at set-up.

:func:`choose` is the one place that decides, from the scene and a survey of its particles
(:func:`cpmpar.geometry.survey`), which effects run.  A model that is off is not built, so it
is not computed, assembled or stored, and costs nothing.  The choices:

==================  ========================================================================
model               active when
==================  ========================================================================
phases              always: the phase table and the phases the fluid holds
tank motion         always; a fixed tank (motion.type = "none") makes no frame transforms
viscosity           physics.viscosity = true
wall ghosts         two phases present and numerics.wall_ghosts = "per_phase"
free surface        the fluid does not fill the tank (some lattice cell inside it is empty)
PPE source          incompressible fluid present (numerics.source, seed.source)
gas law             compressible fluid present (phase or region behaviour = "compressible")
air pockets         physics.air = "pockets" (or "auto" with no air region) and a free surface
pressure gradient   always (numerics.interface_gradient)
stabilisation       numerics.stabilisation = true
shifting            numerics.shifting = true
collision           numerics.collision = true
wall clearance      numerics.wall_clearance > 0
==================  ========================================================================

:meth:`Models.report` lists every model with what it does (or "off") and the reason: the
start of log.txt, ``cpmpar check`` and the ``"physics"`` entry of summary.json show it.

No MPI, no files.
"""
import numpy as np

from . import geometry
from .operators import COND_TOL
from .physics.collision import Collision
from .physics.free_surface import FreeSurface
from .physics.gas import GasLaw
from .physics.motion import TankMotion
from .physics.phases import FluidPhases
from .physics.pockets import AirPockets
from .physics.ppe_source import IncompressibleSource
from .physics.pressure_gradient import PressureGradient
from .physics.shifting import Shifting
from .physics.stabilisation import DynamicStabilisation
from .physics.viscosity import Viscosity
from .physics.wall_ghosts import WallGhosts
from .physics.walls import WallClearance


class Models:
    """The models of one scene.  Attributes are the model objects, or None when off:
    ``phases``, ``motion`` (always present), ``viscosity``, ``wall_ghosts``,
    ``free_surface``, ``source``, ``gas``, ``pockets``, ``gradient`` (always present),
    ``stabilisation``, ``shifting``, ``collision``, ``clearance``; ``reasons`` maps each
    report name to its reason; ``air`` is the air model in force ("none", "pockets" or
    "particles")."""

    ORDER = ("phases", "tank motion", "viscosity", "wall ghosts", "free surface", "PPE source",
             "gas law", "air pockets", "pressure gradient", "stabilisation", "shifting", "collision",
             "wall clearance")

    def __init__(self):
        self.reasons = {}
        self.details = {}

    def _set(self, label, attr, model, detail, reason):
        setattr(self, attr, model)
        self.details[label] = detail
        self.reasons[label] = reason

    def report(self):
        """[{"model", "active", "detail", "reason"}] in step order."""
        out = []
        for label in self.ORDER:
            d = self.details[label]
            out.append({"model": label, "active": d != "off", "detail": d, "reason": self.reasons[label]})
        return out

    def lines(self):
        """The report as aligned text lines."""
        w = max(len(k) for k in self.ORDER)
        return [f"  {r['model']:<{w}}  {r['detail']}  [{r['reason']}]" for r in self.report()]

    @property
    def two_phase(self):
        return self.phases.two_phase


def _on(model):
    return model.describe() if model is not None else "off"


def choose(scene, survey=None):
    """The :class:`Models` of ``scene`` (``survey``: :func:`cpmpar.geometry.survey`, computed
    when not given)."""
    sc = scene
    num, seed = sc.numerics, sc.seed
    survey = survey if survey is not None else geometry.survey(sc)
    l0, dim = sc.l0, sc.dim
    r_e, r_max = num.radius * l0, num.radius_max * l0
    poly = sc.walls[0].polygon
    m = Models()

    phases = FluidPhases(sc, survey)
    m._set("phases", "phases", phases, *phases.describe())

    motion = TankMotion(sc.motion, dim)
    m._set("tank motion", "motion", motion, motion.describe(), f"motion.type = {sc.motion.type!r}")

    if sc.physics.viscosity:
        v = Viscosity(phases)
        m._set("viscosity", "viscosity", v, v.describe(), "physics.viscosity = true")
    else:
        m._set("viscosity", "viscosity", None, "off", "physics.viscosity = false")

    if phases.two_phase and num.wall_ghosts == "per_phase":
        gh = WallGhosts(phases, sc.physics.gravity, r_max, COND_TOL)
        m._set("wall ghosts", "wall_ghosts", gh, gh.describe(), 'numerics.wall_ghosts = "per_phase", two phases')
    else:
        why = ("one phase: no contact line" if not phases.two_phase
               else 'numerics.wall_ghosts = "shared": one ghost for both phases')
        m._set("wall ghosts", "wall_ghosts", None, "off", why)

    if survey["empty"] > 0:
        fs = FreeSurface(l0, r_e, r_max, num.weight, poly, num.surface_diagonal, num.surface_offset,
                         pockets=phases.compressible > 0, dim=dim)
        cells = survey["empty"] + sum(survey["phases"].values())
        m._set("free surface", "free_surface", fs, fs.describe(),
               f"the fluid fills {100.0 * (1 - survey['empty'] / cells):.0f} % of the tank")
    else:
        m._set("free surface", "free_surface", None, "off", "the fluid fills the tank")

    # the air model: physics.air, with "auto" decided from the air regions and the survey
    gas_k = geometry.gas_regions(sc)
    air = sc.physics.air
    if air == "auto":
        if gas_k:
            m.air, air_why = "particles", f"physics.air = \"auto\": the scene gives air regions (fluid[{', '.join(map(str, gas_k))}])"
        elif survey["empty"] > 0:
            m.air, air_why = "pockets", "physics.air = \"auto\": a free surface and no air region"
        else:
            m.air, air_why = "none", "physics.air = \"auto\": the fluid fills the tank"
    else:
        m.air, air_why = air, f"physics.air = {air!r}"
    pockets_on = m.air == "pockets" and survey["empty"] > 0

    incompressible = sum(survey["phases"].values()) > phases.compressible
    if incompressible:
        form = "seed" if seed.source else num.source
        expansion = num.source_expansion == "on"
        # the position correction is for scenes without compressible air: with a pocket the
        # main job's interface air particles blew up at t = 1.5-3.9 s in every variant tried
        # (docs/free_surface.md, "The position correction and compressible air")
        position = num.source_position and form == "mixed" and not phases.compressible
        src = IncompressibleSource(form, expansion, l0, phases, dim, position=position,
                                   gravity=float(np.linalg.norm(sc.physics.gravity)))
        pos_why = "source_position = " + ("true, not applied with compressible air"
                                          if num.source_position and phases.compressible
                                          else str(num.source_position).lower())
        m._set("PPE source", "source", src, src.describe(),
               "seed.source = true" if seed.source else
               f"numerics.source = {num.source!r}, source_expansion = {num.source_expansion!r}, "
               + pos_why)
    else:
        m._set("PPE source", "source", None, "off", "no incompressible fluid")

    if phases.compressible:
        gas = GasLaw(phases, sc.physics.p_atm, l0, seed.air_density, seed.linearisation, dim)
        m._set("gas law", "gas", gas, gas.describe(), "compressible fluid regions")
    else:
        m._set("gas law", "gas", None, "off", "no compressible fluid")

    why = air_why
    if pockets_on:
        pk = AirPockets(sc, survey["voids"])
        m._set("air pockets", "pockets", pk, pk.describe(), why)
    else:
        if m.air == "pockets":
            why += ": the fluid fills the tank, no void to detect"
        elif m.air == "none" and gas_k:
            why += f": air regions fluid[{', '.join(map(str, gas_k))}] left empty, at p_atm"
        elif m.air == "particles":
            why += "" if gas_k else ": no air region"
        m._set("air pockets", "pockets", None, "off", why)

    grad = PressureGradient(phases, num.interface_gradient == "same_phase", r_e, r_max, num.weight,
                            ghosts=m.wall_ghosts)
    m._set("pressure gradient", "gradient", grad, grad.describe(),
           f"numerics.interface_gradient = {num.interface_gradient!r}")

    if num.stabilisation:
        ds = DynamicStabilisation(l0, phases)
        m._set("stabilisation", "stabilisation", ds, ds.describe(), "numerics.stabilisation = true")
    else:
        m._set("stabilisation", "stabilisation", None, "off", "numerics.stabilisation = false")

    for label, attr, on, make, why in (
            ("shifting", "shifting", num.shifting, lambda: Shifting(l0, dim), "numerics.shifting"),
            ("collision", "collision", num.collision, lambda: Collision(l0), "numerics.collision"),
            ("wall clearance", "clearance", num.wall_clearance > 0,
             lambda: WallClearance(num.wall_clearance, l0, poly), "numerics.wall_clearance")):
        model = make() if on else None
        val = (f" = {num.wall_clearance:g}" if attr == "clearance"
               else f" = {str(on).lower()}")
        m._set(label, attr, model, _on(model), why + val)
    return m
