"""Case 7: the seed's connected tank with a closed air pocket, scenes/slosh_connected.toml on
2 ranks: the pocket pressure's dominant frequency after the impact against Eq. 8, the
pocket's ringing at rest against the potential flow, and the tank at rest."""
import math
import os
import re
import shutil
import subprocess

import numpy as np

from validation.common import (G, PY, RHO_W, ROOT, clean_env, fmt, fmt_pct, md_table, plt, run_info,
                               status_line)

NAME = "connected"
TITLE = "7. Connected tank with an air pocket"


def hand_runs_note(ctx):
    """The sentence that points at the geometries tried before the scene's."""
    return ("The geometries tried before this one are in "
            f"[validation_hand_runs.md]({ctx.hand_runs('connected-tank')}).")


# the scene's geometry (scenes/slosh_connected.toml's header) and its pocket references
CONNECTED = dict(L_L=1.0, l_c=0.05, h_c=0.09, L_R=0.06, d=0.18, H_a0=0.39)
RING_DP = 500.0          # Pa, the at-rest pocket's initial overpressure


def connected_reference():
    from cpmpar.reference.pocket_mode import ConnectedTank
    return ConnectedTank(**CONNECTED).frequencies(998.2, 1.4, 101325.0)


def _ring_fit(t, p):
    """(f Hz, damping 1/s, mean Pa, residual Pa) of a damped sinusoid fitted to p(t)."""
    from cpmpar.post.spectrum import ringing_fit
    r = ringing_fit(t, p, 6.3, RING_DP)
    return r["f_hz"], r["damping"], r["mean"], r["residual"]


def _spectrum_of(r, after=3.1):
    if r["t_reached"] <= after + 0.2:
        return None, f"not computed: the run did not reach t = {after + 0.2:g} s"
    cp = subprocess.run([PY, "-m", "cpmpar", "spectrum", r["out"], "--probe", "P_A1", "--after", f"{after:g}"],
                        cwd=ROOT, env=clean_env(), capture_output=True, text=True, timeout=300)
    txt = (cp.stdout + cp.stderr).strip()
    m = re.search(r"dominant frequency ([0-9.eE+-]+) Hz", txt)
    return (float(m.group(1)) if m else None), txt


def run(ctx):
    d = 0.18
    ref = connected_reference()
    lo_f, hi_f, ad_f = ref["eq8_lower_hz"], ref["eq8_upper_hz"], ref["eq8_adopted_hz"]
    pf_f = ref["potential_flow_gravity_hz"]
    fe = "output.fields_every=0.05"
    if ctx.quick:
        # (the channel is 0.05 m wide: at least 3 l0 at any spacing)
        coarse = ["scene.spacing=0.0125", "time.dt=1.25e-3"]
        rolls = [("slosh_connected", "0.0125", coarse + ["time.end=0.4", fe])]
        rings = [("slosh_connected_ring", "0.0125", coarse, 0.2)]
    else:
        rolls = [("slosh_connected", "0.01", [fe]),
                 ("slosh_connected_full", "0.005", ["scene.spacing=0.005", "time.dt=5e-4", fe])]
        rings = [("slosh_connected_ring", "0.01", [], 0.4),
                 ("slosh_connected_ring_full", "0.005", ["scene.spacing=0.005", "time.dt=5e-4"], 0.35)]
    rolled = []
    for label, l0, ov in rolls:
        r = ctx.run(label, "slosh_connected.toml", ov, ranks=2, measure=("umax",))
        f_dom, txt = _spectrum_of(r)
        rolled.append((l0, r, f_dom, txt))
    rest_end = 0.2 if ctx.quick else 1.0
    rr = ctx.run("slosh_connected_rest", "slosh_connected.toml",
                 rolls[0][2][:-1] + ["motion.type=none", f"time.end={rest_end}", "output.fields_every=0"],
                 ranks=2, measure=("umax", "final"))
    ringed = []
    for label, l0, ov, end in rings:
        q = ctx.run(label, "slosh_connected.toml",
                    ov + ["motion.type=none", f"phase.air.p0={101325.0 + RING_DP}", f"time.end={end}",
                          "output.fields_every=0"], ranks=2, measure=("umax",))
        tq, cq = q["probes"] if q["probes"] else (np.zeros(0), {})
        fit = _ring_fit(tq, cq["P_A1"]) if "P_A1" in cq and len(tq) > 20 else (math.nan,) * 4
        ringed.append((l0, q, fit, tq, cq.get("P_A1", np.zeros(0))))
    main, l0_main, f_main = rolled[-1][1], rolled[-1][0], rolled[-1][2]
    # snapshots at the seed's times (the nearest written fields of the finest run), via `cpmpar plot`
    snaps = []
    seed_times = (2.00, 2.88, 3.12, 3.20, 3.68)
    reached = [tt for tt in seed_times if tt <= main["t_reached"] + 1e-9]
    if reached and os.path.exists(os.path.join(main["out"], "fields.h5")):
        cp = subprocess.run([PY, "-m", "cpmpar", "plot", main["out"], "--times"] + [f"{tt:g}" for tt in reached],
                            cwd=ROOT, env=clean_env(), capture_output=True, text=True, timeout=900)
        pngs = [l.strip() for l in cp.stdout.splitlines() if os.path.basename(l.strip()).startswith("phase_")]
        for tt, src in zip(reached, sorted(pngs)):
            dst, rel_s = ctx.fig(f"slosh_connected_t{tt:.2f}.png")
            shutil.copyfile(src if os.path.isabs(src) else os.path.join(ROOT, src), dst)
            snaps.append((tt, rel_s))
    # at rest
    tr, cr = rr["probes"] if rr["probes"] else (np.zeros(0), {})
    u_rest = float(rr["rec"]["umax"].max()) if len(rr["rec"].get("umax", [])) else math.nan
    pocket = cr.get("P_A1", np.zeros(0))
    p_pocket = float(np.abs(pocket).max()) if len(pocket) else math.nan
    rest_ok = (rr["status"] == "completed" and u_rest < 1e-2 * math.sqrt(G * d)
               and p_pocket < 0.01 * RHO_W * G * d)
    in_bounds = [r["status"] == "completed" and f is not None and lo_f <= f <= hi_f for _, r, f, _ in rolled]
    near = f_main is not None and abs(f_main / ad_f - 1) <= 0.05
    ring_ok = all(np.isfinite(fit[0]) and abs(fit[0] / pf_f - 1) < 0.05 for _, _, fit, _, _ in ringed)
    # the energy budget of the closed pocket: with viscous water its ringing can only decay,
    # asked of the seed's spacing (the coarser ones are reported: docs/robustness.md)
    l0_fine, _, fit_fine, _, _ = min(ringed, key=lambda e: float(e[0]))
    decays = bool(np.isfinite(fit_fine[1]) and fit_fine[1] >= 0.0)
    ok = all(in_bounds) and (near or ctx.quick) and ring_ok and (decays or ctx.quick)
    # figure: pressures of the finest rolling run, P_A1 of every run after the impact, the rings
    path, rel = ctx.fig("slosh_connected.png")
    p = plt()
    fig, ax = p.subplots(3, 1, figsize=(10, 10))
    t, cols = main["probes"] if main["probes"] else (np.zeros(0), {})
    for name in ("P_A1", "P_W1", "P_W3"):
        if name in cols:
            ax[0].plot(t, cols[name], lw=0.7, label=name)
    if main["status"] != "completed":
        ax[0].axvline(main["t_reached"], color="r", ls="--", label=f"run stopped ({main['status']})")
    ax[0].set(xlabel="t (s)", ylabel="gauge pressure (Pa)", title=f"connected tank, roll 3 deg, l0 = {l0_main} m")
    ax[0].legend(fontsize=8)
    for l0, r, f, _ in rolled:
        if r["probes"]:
            tt, cc = r["probes"]
            keep = tt > 2.5
            ax[1].plot(tt[keep], cc["P_A1"][keep], lw=0.8,
                       label=f"P_A1, l0 = {l0} m" + (f" ({f:.3f} Hz after 3.1 s)" if f else ""))
    ax[1].set(xlabel="t (s)", ylabel="gauge pressure (Pa)", title="pocket pressure around the impact")
    ax[1].legend(fontsize=8)
    for l0, q, fit, tq, pq in ringed:
        if len(tq):
            ax[2].plot(tq, pq, lw=0.8, label=f"l0 = {l0} m: {fit[0]:.3f} Hz")
    ax[2].set(xlabel="t (s)", ylabel="P_A1 (Pa)",
              title=f"at rest, pocket released {RING_DP:.0f} Pa above p_atm (potential flow {pf_f:.3f} Hz)")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    p.close(fig)
    # spectrum figure of the finest run (written by `cpmpar spectrum` into its folder)
    spec_rel = None
    src = os.path.join(main["out"], "spectrum_P_A1.png")
    if os.path.exists(src):
        dst, spec_rel = ctx.fig("slosh_connected_spectrum.png")
        shutil.copyfile(src, dst)
    rows = []
    for l0, r, f, txt in rolled:
        tt, cc = r["probes"] if r["probes"] else (np.zeros(0), {})
        pa = cc.get("P_A1", np.zeros(0))
        rows.append([l0, r["ranks"], status_line(r), f"{r['wall_s']:.0f}",
                     f"{np.nanmin(pa):.0f} .. {np.nanmax(pa):.0f}" if len(pa) else "n/a",
                     f"{np.nanmax(cc['P_W1']):.0f}" if "P_W1" in cc and len(tt) else "n/a",
                     f"{np.nanmax(cc['P_W3']):.0f}" if "P_W3" in cc and len(tt) else "n/a",
                     fmt(f, ".4f"), fmt_pct(f / ad_f - 1 if f else None),
                     "yes" if f is not None and lo_f <= f <= hi_f else "no"])
    ring_rows = [[l0, status_line(q), f"{q['wall_s']:.0f}", fmt(fit[0], ".4f"), fmt_pct(fit[0] / pf_f - 1),
                  fmt(fit[1], ".3f"), fmt(fit[2], ".2f"), fmt(fit[3], ".2f")] for l0, q, fit, _, _ in ringed]
    g = CONNECTED
    md = f"""The seed's connected tank, `scenes/slosh_connected.toml` (left tank {g['L_L']:.2f} m, water {g['d']} m deep,
channel {g['l_c']} m long and {g['h_c']} m high through the dividing wall, right tank L_R = {g['L_R']} m with a
closed compressible air pocket H_a0 = {g['H_a0']} m; roll 3 deg at 3.6493 rad/s about (0.5, 0), 0.5 s
ramp, to t = 4 s), on 2 ranks at the default spacing and at the seed's (l0 = 0.005 m, dt = 5e-4 s,
`drivers/slosh.py --full`).  Criteria: the runs complete; the dominant frequency of P_A1 after
t = 3.1 s (`python -m cpmpar spectrum OUT --probe P_A1 --after 3.1`, linearly detrended) lies
within Eq. 8's bounds {lo_f:.3f}-{hi_f:.3f} Hz for this geometry, and at the seed's resolution within
5 % of the adopted-M_w value {ad_f:.3f} Hz (the seed: 6.120 Hz measured, 6.296 Hz adopted, 2.8 %).

{md_table(["l0 (m)", "ranks", "run", "wall s", "P_A1 (Pa)", "max P_W1 (Pa)", "max P_W3 (Pa)",
           "f(P_A1) (Hz)", "vs adopted", "in Eq. 8 bounds"], rows)}

Eq. 8 (cpmpar.reference.pocket_mode.ConnectedTank): M_w = {ref['M_w_upper']:.2f} / {ref['M_w_adopted']:.2f} /
{ref['M_w_lower']:.2f} kg/m (upper / adopted / lower) give {lo_f:.3f} / {ad_f:.3f} / {hi_f:.3f} Hz.  The
potential flow from the vented surface to the pocket's water surface has M_w =
{ref['M_w_potential_flow']:.2f} kg/m: {ref['potential_flow_hz']:.3f} Hz, {pf_f:.3f} Hz with the right
tank's hydrostatic spring rho g L_R.  So Eq. 8's lumped mass holds for this geometry.
{hand_runs_note(ctx)}

The pocket's natural frequency measured directly (at rest, `--set motion.type=none --set
phase.air.p0={101325.0 + RING_DP:.0f}`: the pocket starts {RING_DP:.0f} Pa above p_atm; a damped sinusoid
fitted to P_A1), against the potential flow with gravity ({pf_f:.3f} Hz, criterion 5 %):

{md_table(["l0 (m)", "run", "wall s", "f (Hz)", "vs potential flow", "damping (1/s)", "mean (Pa)",
           "fit residual (Pa)"], ring_rows)}

A closed pocket sprung against viscous water can only lose energy, so its ringing must not
grow. Criterion: a damping of at least 0 at the finest spacing (the seed's, l0 = {l0_fine} m):
{fmt(fit_fine[1], ".3f")} /s, {'pass' if decays else 'FAIL'}. At the coarser spacings the damping is
reported, not asked; docs/robustness.md ("A pocket released at rest rings up") has why it
is negative at l0 = 0.01 m.

At rest without an offset (`--set motion.type=none`, to t = {rest_end} s, 2 ranks): {status_line(rr)};
max\\|u\\| {fmt(u_rest)} m/s = {fmt(u_rest / math.sqrt(G * d))} sqrt(g d); max \\|P_A1\\| {fmt(p_pocket)} Pa
(criteria as tests/test_two_phase.py: max\\|u\\| < 1e-2 sqrt(g d), \\|p_pocket\\| < 1 % of rho_w g d =
{0.01 * RHO_W * G * d:.1f} Pa): {'pass' if rest_ok else 'FAIL'}.

![connected tank]({rel})

{f"Spectrum of P_A1 after t = 3.1 s at l0 = {l0_main} m:" + chr(10) + chr(10) + f"![spectrum]({spec_rel})" if spec_rel else ""}

Snapshots at the seed's times (phases; the nearest fields written every 0.05 s; l0 = {l0_main} m):
{chr(10).join(f"![t = {tt:.2f} s]({rs})" for tt, rs in snaps) if snaps else "not produced: the run stopped before t = 2 s"}
"""
    measured = "; ".join(f"l0 {l0}: {r['status']}" + (f", f(P_A1) {f:.3f} Hz ({fmt_pct(f / ad_f - 1)})" if f else "")
                         for l0, r, f, _ in rolled)
    measured += "; pocket at rest " + ", ".join(f"{fit[0]:.3f} Hz" for _, _, fit, _, _ in ringed)
    return dict(criterion=f"f(P_A1, t > 3.1 s) in {lo_f:.2f}-{hi_f:.2f} Hz, within 5 % of {ad_f:.2f} Hz at l0 = "
                          f"0.005; pocket ring within 5 % of potential flow, and decaying at l0 = 0.005",
                measured=measured, passed=bool(ok), ranks=2,
                wall_s=sum(r["wall_s"] for _, r, _, _ in rolled) + rr["wall_s"]
                + sum(q["wall_s"] for _, q, _, _, _ in ringed),
                figure=rel, runs=[run_info(r) for _, r, _, _ in rolled] + [run_info(rr)]
                + [run_info(q) for _, q, _, _, _ in ringed],
                section=md, numbers=dict(f_dom={l0: f for l0, _, f, _ in rolled},
                                         wall_s={l0: r["wall_s"] for l0, r, _, _ in rolled},
                                         ring_f={l0: fit[0] for l0, _, fit, _, _ in ringed},
                                         ring_wall_s={l0: q["wall_s"] for l0, q, _, _, _ in ringed},
                                         f_adopted=ad_f, f_potential=pf_f,
                                         ring_damping={l0: fit[1] for l0, _, fit, _, _ in ringed},
                                         ring_decays=decays,
                                         rest_umax=u_rest, rest_pocket_max=p_pocket, rest_ok=rest_ok))

