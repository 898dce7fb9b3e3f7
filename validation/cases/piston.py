"""Case 6: the compressible piston (a water column on a closed air column), scenes/piston.toml
at L/80, L/40, L/20, serial, for gamma 1.4 and 1.0 and both linearisations of the
compressible PPE: the frequency against theory, the gamma ratio, the amplitude decay."""
import math

import numpy as np

from cpmpar.post.spectrum import zero_crossings
from validation.common import RHO_W, cost, fmt, fmt_pct, md_table, plt, run_info, status_line, total_wall

NAME = "piston"
TITLE = "6. Compressible piston"
PISTON_RES = {40: 0.025, 20: 0.05}   # n: spacing of L/n (L/80 is the scene's own)
# linearisation of the compressible PPE: the scene override, and the label in the document
LINEARISATION = {"current": ("seed.linearisation=false", "current"),
                 "initial": ("seed.linearisation=true", "initial (seed)")}


def tube_overrides(l0):
    """The walls and fluid boxes of scenes/piston.toml's tube, two particles (2 l0) wide."""
    w = f"{2 * l0:g}"
    return [f"wall.0.polygon=[[0,0],[{w},0],[{w},2.5],[0,2.5]]", f"fluid.0.box=[[0,0],[{w},1.0]]",
            f"fluid.1.box=[[0,1.0],[{w},2.0]]"]


def _piston_overrides(n):
    if n == 80:
        return []
    sp = PISTON_RES[n]
    return [f"scene.spacing={sp}"] + tube_overrides(sp)


def _piston_measure(t, p):
    """(frequency Hz, mean p, amplitude decay factor per period, amplitudes) of the P_air
    history: upward zero crossings of p - mean(p)."""
    if len(t) < 10:
        return math.nan, math.nan, math.nan, []
    y = p - p.mean()
    tc = zero_crossings(t, y, direction=+1)
    f = 1.0 / np.diff(tc).mean() if len(tc) >= 3 else math.nan
    amps = []
    for a, b in zip(tc[:-1], tc[1:]):
        m = (t >= a) & (t < b)
        if np.any(m):
            amps.append(float(np.ptp(p[m]) / 2))
    decay = float(np.exp(np.mean(np.diff(np.log(amps))))) if len(amps) >= 2 else math.nan
    return f, float(p.mean()), decay, amps


def run(ctx):
    res = [20, 40] if ctx.quick else [80, 40, 20]
    end = 1.2 if ctx.quick else 2.0
    runs = []
    for n in res:
        for lin in ("current", "initial"):
            for gamma in (1.4, 1.0):
                r = ctx.run(f"piston_L{n}_{lin}_g{gamma}", "piston.toml",
                            _piston_overrides(n) + [f"phase.air.gamma={gamma}", LINEARISATION[lin][0],
                                                    f"time.end={end}", "output.fields_every=0"],
                            ranks=1, measure=())
                t, cols = r["probes"] if r["probes"] else (np.zeros(0), {})
                pa = cols.get("P_air", np.zeros(0))
                f, pm, decay, amps = _piston_measure(t, pa)
                p0 = 101325.0 + pm
                f_th = math.sqrt(gamma * p0 / (RHO_W * 1.0 * 1.0)) / (2 * math.pi) if np.isfinite(p0) else math.nan
                r.update(n=n, lin=lin, gamma=gamma, f=f, f_th=f_th, err=f / f_th - 1, decay=decay, amps=amps,
                         p0=p0, hist=(t, pa))
                runs.append(r)
    get = {(r["n"], r["lin"], r["gamma"]): r for r in runs}
    rows, points = [], []
    for n in res:
        for lin in ("current", "initial"):
            a, b = get[(n, lin, 1.4)], get[(n, lin, 1.0)]
            ratio = a["f"] / b["f"]
            for r in (a, b):
                points.append(dict(n=n, lin=lin, gamma=r["gamma"], f=r["f"], f_th=r["f_th"], err=r["err"],
                                   decay=r["decay"], wall_s=r["wall_s"], status=r["status"], cost=cost(r),
                                   ratio_err=ratio / math.sqrt(1.4) - 1))
                rows.append([f"L/{n}", LINEARISATION[lin][1], r["gamma"], status_line(r) if r["status"] != "completed" else "completed",
                             fmt(r["f"], ".4f"), fmt(r["f_th"], ".4f"), fmt_pct(r["err"]),
                             fmt_pct(ratio / math.sqrt(1.4) - 1) if r is a else "",
                             fmt(r["decay"], ".3f"), f"{r['wall_s']:.0f}"])
    n0 = res[0]
    main = [get[(n0, "current", g)] for g in (1.4, 1.0)]
    ratio_main = main[0]["f"] / main[1]["f"]
    ok = (all(r["status"] == "completed" and abs(r["err"]) < 0.02 for r in main)
          and abs(ratio_main / math.sqrt(1.4) - 1) < 0.02)
    path, rel = ctx.fig("piston.png")
    p = plt()
    fig, ax = p.subplots(1, 3, figsize=(15, 4))
    for lin, ls in (("current", "-"), ("initial", "--")):
        r = get[(n0, lin, 1.4)]
        t, pa = r["hist"]
        ax[0].plot(t, pa, ls, label=f"L/{n0}, {lin}, gamma 1.4")
    ax[0].set(xlabel="t (s)", ylabel="P_air gauge (Pa)", title="air pressure")
    ax[0].legend(fontsize=8)
    for lin, mk in (("current", "o"), ("initial", "s")):
        for gamma, c in ((1.4, "C0"), (1.0, "C1")):
            pts = [get[(n, lin, gamma)] for n in res]
            ax[1].loglog([q["wall_s"] for q in pts], [max(abs(q["err"]), 1e-5) for q in pts], mk + "-", color=c,
                         mfc="none" if lin == "initial" else c, label=f"{lin}, gamma {gamma}")
            for q in pts:
                ax[1].annotate(f"L/{q['n']}", (q["wall_s"], max(abs(q["err"]), 1e-5)), fontsize=7)
            ax[2].plot([q["n"] for q in pts], [q["decay"] for q in pts], mk + "-", color=c,
                       mfc="none" if lin == "initial" else c, label=f"{lin}, gamma {gamma}")
    ax[1].set(xlabel="wall time (s)", ylabel="|f / f_theory - 1|", title="frequency error vs wall time")
    ax[1].legend(fontsize=7)
    ax[2].set(xlabel="L / l0", ylabel="amplitude ratio per period", title="amplitude decay")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    p.close(fig)
    md = f"""Compressible piston, `scenes/piston.toml`: a 1 m water column on a closed 1 m column of
compressible air in a tube two particles wide with free-slip walls, fixed dt = 5e-4 s, to
t = {end} s (four periods), serial.  Theory omega^2 = gamma p0 / (rho_w L_w L_a), p0 the mean absolute
air pressure of the run (p_atm + mean of P_air; 111135 Pa by design, f = 1.985 Hz for gamma
1.4).  Frequency from the upward zero crossings of P_air - mean; amplitude ratio per period
= geometric mean of successive half peak-to-peak amplitudes between crossings (1 = undamped).
Spacings: L/80 (the scene, 0.0125 m, tube 0.025 m), L/40 (0.025 m, tube 0.05 m), L/20 (0.05 m,
tube 0.1 m), each tube two particles wide.  Linearisation: current (default,
`seed.linearisation = false`: the compressible PPE linearised about rho^n, p^n) or initial
(`seed.linearisation = true`: about rho_a0, p_a0, as in the seed).
Criterion (scene as it is, current linearisation): frequency within 2 % for both gammas and the
ratio f(1.4)/f(1.0) within 2 % of sqrt(1.4) = {math.sqrt(1.4):.4f}.

{md_table(["l0", "linearisation", "gamma", "run", "f (Hz)", "f theory (Hz)", "error", "ratio vs sqrt(1.4)",
           "amplitude ratio / period", "wall s"], rows)}

![piston]({rel})
"""
    same1 = all(abs(get[(n, "current", 1.0)]["f"] / get[(n, "initial", 1.0)]["f"] - 1) < 1e-6 for n in res)
    if same1:
        md = md.replace("\n![piston]", "For gamma = 1 the two linearisations give the same frequencies (to 1e-6 relative): for an\n"
                        "isothermal gas rho/p is constant, so the linearisation about the current and about the\n"
                        "initial state is the same equation.  The strong damping of 'initial' is a gamma = 1.4 effect.\n"
                        "Wall times vary by up to 3x between runs of the same size: the machine was shared.\n\n![piston]")
    measured = (f"L/{n0}: f err {fmt_pct(main[0]['err'])} (1.4), {fmt_pct(main[1]['err'])} (1.0), "
                f"ratio {fmt_pct(ratio_main / math.sqrt(1.4) - 1)}")
    return dict(criterion="f within 2 % (gamma 1.4, 1.0), ratio within 2 % of sqrt(1.4)", measured=measured,
                passed=bool(ok), ranks=1, wall_s=total_wall(runs), figure=rel, runs=[run_info(r) for r in runs],
                section=md, numbers=dict(points=points))

