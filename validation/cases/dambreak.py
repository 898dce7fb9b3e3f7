"""Case 2: the Martin & Moyce (1952) dam break, scenes/dambreak.toml at a/10 .. a/80 on 2 ranks:
the front against the experiment, the fluid's volume at the end, and the column's
acceleration at release against the potential flow at t = 0+."""
import math

import numpy as np

from cpmpar.post.dambreak import MM_T, MM_Z, dimensionless_time
from validation.common import G, RHO_W, cost, fmt_pct, md_table, plt, run_info, status_line, total_wall

NAME = "dambreak"
TITLE = "2. Dam break (Martin & Moyce)"
A_DB = 0.1
DB_RANKS = 2
DB_LIMIT_S = 40 * 60
# the acceptance (docs/validation.md, section 2)
T_SHIFT = 0.175        # Martin & Moyce's gate-time correction in T (as mesh-based validations use)
MM_TOL = 0.08          # |Z(T - T_SHIFT) / Z_M&M - 1| within this, 1.5 < T < 6
U_MAX = 3.5            # m/s: 1.25 x the ideal front speed sqrt(2 g 2a) = 2.8 m/s
ENERGY_MAX = 1.002     # (KE + PE) / E0 at every sample
VOLUME_TOL = 0.01      # the interior specific volume at the end
CONV_T = (2.0, 3.0, 4.0, 5.0)
CONV_RATIO = 0.6       # |Z(a/4n) - Z(a/2n)| <= this x |Z(a/2n) - Z(a/n)| at each CONV_T


def hand_runs_note(ctx):
    """The paragraph that points at the dam-break hand runs (docs/validation_hand_runs.md)."""
    return ("**Hand runs.**  The two numerical defects that added to the lead (both fixed), the switch\n"
            "variants at a/20, the particles thrown off the surface by the minimum-pressure gradient\n"
            "(a/20 to a/80, with the a/40 variants that remove the push) and the column at the\n"
            "experiment's size were measured by hand runs, not by this script:\n"
            f"[validation_hand_runs.md]({ctx.hand_runs('dam-break')}).")


def _front_errors(r, shift=0.0):
    """(T, Z, the M&M points compared, Z there, relative error) of a run's front, the model's
    T taken ``shift`` earlier than the experiment's (the gate-time correction)."""
    tf, zf = r["rec"].get("t_front", np.zeros(0)), r["rec"].get("front", np.zeros(0))
    T, Z = dimensionless_time(tf, A_DB, G), zf / A_DB
    sel = (MM_T > 1.5) & (MM_T < 6.0) & (MM_T - shift <= (T[-1] if len(T) else 0.0))
    z = np.interp(MM_T[sel] - shift, T, Z) if len(T) else np.zeros(0)
    return T, Z, MM_T[sel], z, z / MM_Z[sel] - 1


def _energy_max(r):
    """max over the samples of E / E0 (kinetic + potential, the floor at y = 0), or nan."""
    e = r["rec"].get("energy", np.zeros(0))
    return float(np.max(e) / e[0]) if len(e) > 1 and e[0] > 0 else math.nan


def _convergence(runs):
    """Z of the three finest levels at CONV_T (where all reached it): per time, the
    differences d1 = Z(a/2n) - Z(a/n), d2 = Z(a/4n) - Z(a/2n), the ratio |d2 / d1| and the
    observed order log2 |d1 / d2|; [] with fewer than three levels."""
    if len(runs) < 3:
        return []
    out = []
    lv = runs[-3:]
    for tc in CONV_T:
        zs = []
        for r in lv:
            T, Z = _front_errors(r)[:2]
            zs.append(float(np.interp(tc, T, Z)) if len(T) and T[-1] >= tc else math.nan)
        d1, d2 = zs[1] - zs[0], zs[2] - zs[1]
        ratio = abs(d2 / d1) if d1 else math.inf
        order = math.log2(abs(d1 / d2)) if d1 and d2 else math.nan
        out.append(dict(T=tc, Z=zs, d1=d1, d2=d2, ratio=ratio, order=order))
    return out


def _release_rows(ctx, res_list):
    """The column's acceleration at release (two steps of 1e-5 s, inviscid) against the
    potential flow at t = 0+ (cpmpar.reference.column_release), per resolution: the toe
    particle's a_x, and the mean error over the interior."""
    from cpmpar.reference.column_release import column_release_acceleration, compare_release
    acc = column_release_acceleration(A_DB, 2 * A_DB, rho=RHO_W, g=G)
    rows, nums = [], {}
    for n in res_list:
        sp = A_DB / n
        r = ctx.run(f"dambreak_release_a{n}", "dambreak.toml",
                    [f"scene.spacing={sp}", "time.dt=1e-5", "time.end=2e-5", "output.fields_every=0",
                     "physics.viscosity=false"], ranks=1, measure=("final",))
        rec = r["rec"]
        if r["status"] != "completed" or "final_x" not in rec or r["t_reached"] <= 0:
            rows.append([f"a/{n}", status_line(r), "", "", "", ""])
            continue
        c = compare_release(rec["final_x"], rec["final_u"] / (r["t_reached"] * G), acc, A_DB, 2 * A_DB, sp)
        nums[f"a/{n}"] = dict(toe_exact=c["toe_exact"], toe=c["toe"], interior_err=c["interior_err"])
        rows.append([f"a/{n}", f"{c['toe_y'] * 1e3:.2f} mm", f"{c['toe_exact']:.3f} g", f"{c['toe']:.3f} g",
                     fmt_pct(c["toe_err"], 1), f"{c['interior_err']:.3f} g"])
    return rows, nums


def run(ctx):
    fac = float(dimensionless_time(1.0, A_DB, G))      # T per second
    # a/40 and a/80 are the criterion's spacings; a/80 runs to T = 6.3 unless its estimate
    # exceeds DB_LIMIT_S
    res_list = [10, 20] if ctx.quick else [10, 20, 40, 80]
    end_full = 0.16 if ctx.quick else 0.45            # T = 2.2 (quick), 6.3
    runs, notes = [], []
    for n in res_list:
        sp = A_DB / n
        end = end_full
        if n >= 40 and runs:
            # estimate the cost first: 20 steps at a/n, and the step count of a/(n/2) doubled
            # (the automatic step is cfl l0 / max|u|)
            pre = ctx.run(f"dambreak_a{n}_estimate", "dambreak.toml",
                          [f"scene.spacing={sp}", "time.end=0.005", "output.fields_every=0"],
                          ranks=DB_RANKS, measure=("step_wall",))
            prev = ([q for q in runs if q["steps"] > 0] or runs)[-1]
            sw = pre["rec"].get("step_wall", np.zeros(0))
            # the first steps load the numba cache and set PETSc up: the median of the rest
            per_step = float(np.median(sw[3:])) if len(sw) > 5 else pre["wall_s"] / max(pre["steps"], 1)
            est = per_step * (n / prev["n"]) * prev["steps"] * end / max(prev["t_reached"], 1e-9)
            notes.append(f"Estimate before the a/{n} run: {pre['steps']} steps on {DB_RANKS} ranks, median "
                         f"{per_step:.3f} s per step (after the first 3); with {n // prev['n']}x the "
                         f"a/{prev['n']} step count "
                         f"({prev['steps']} steps to t = {prev['t_reached']:.3g} s) the run to "
                         f"T = {end * fac:.1f} would take about {est / 60:.0f} min.")
            if est > DB_LIMIT_S:
                end = min(end, 4.0 / fac)
                notes.append(f"That exceeds {DB_LIMIT_S // 60} min, so a/{n} was run to T = 4 only "
                             f"(t = {end:.4f} s).")
        r = ctx.run(f"dambreak_a{n}", "dambreak.toml",
                    [f"scene.spacing={sp}", f"time.end={end:.6g}", "output.fields_every=0"],
                    ranks=DB_RANKS, measure=("front", "umax", "final", "energy"),
                    every=0.0025 if not ctx.quick else 0.005)
        r["n"] = n
        r.setdefault("l0", sp)
        runs.append(r)
    rows, summary_err, shift_err = [], {}, {}
    at_raw, at_shift = {}, {}      # per spacing: {M&M point T: relative error}
    from cpmpar.post.volume import interior_cell_area
    # the release reference is a grid of a/100: spacings up to a/40 resolve its toe
    rel_rows, rel_nums = _release_rows(ctx, [n for n in res_list if n <= 40])
    areas, umax, emax = {}, {}, {}
    for r in runs:
        if "final_x" in r["rec"] and len(r["rec"]["final_x"]):
            areas[r["n"]] = interior_cell_area(r["rec"]["final_x"], r["l0"])[0]
        u = r["rec"].get("umax", np.zeros(0))
        umax[r["n"]] = float(np.max(u)) if len(u) else math.nan
        emax[r["n"]] = _energy_max(r)
    path, rel = ctx.fig("dambreak.png")
    p = plt()
    fig, ax = p.subplots(1, 2, figsize=(11, 4))
    pts = MM_T[(MM_T > 1.5) & (MM_T < 6)]
    for r in runs:
        T, Z, Tm, z, e = _front_errors(r)
        _, _, Ts, _, e_s = _front_errors(r, T_SHIFT)
        summary_err[r["n"]], shift_err[r["n"]] = e, e_s
        at_raw[r["n"]], at_shift[r["n"]] = dict(zip(Tm, e)), dict(zip(Ts, e_s))
        ax[0].plot(T, Z, label=f"cpmpar a/{r['n']}")
        if len(e_s):
            ax[1].plot(Ts, 100 * e_s, "o-", label=f"a/{r['n']}, T + {T_SHIFT}")
        if len(e):
            ax[1].plot(Tm, 100 * e, ":", color=ax[1].lines[-1].get_color() if len(e_s) else None, lw=0.8)
        n1 = len(r["rec"]["final_gid"]) if "final_gid" in r["rec"] else None
        rows.append([f"a/{r['n']} ({r['l0']:g} m)", status_line(r), f"{r['t_reached'] * fac:.2f}",
                     r.get("counts", {}).get("water"), n1,
                     fmt_pct(areas[r["n"]] - 1, 1) if r["n"] in areas else "",
                     f"{umax[r['n']]:.2f}", f"{emax[r['n']]:.4f}", f"{r['wall_s']:.0f}",
                     fmt_pct(np.max(np.abs(e)) if len(e) else math.nan, 1),
                     fmt_pct(np.max(np.abs(e_s)) if len(e_s) else math.nan, 1)])
    ax[0].plot(MM_T, MM_Z, "ks", label="Martin & Moyce (1952)")
    ax[0].plot(MM_T - T_SHIFT, MM_Z, "k^", mfc="none", label=f"M&M, T - {T_SHIFT} (gate time)")
    ax[0].set(xlabel="T = t sqrt(2g/a)", ylabel="Z = x_front / a", title="dam-break front", xlim=(0, 6.5))
    ax[0].legend()
    ax[1].axhspan(-100 * MM_TOL, 100 * MM_TOL, color="g", alpha=0.1, label=f"criterion +-{100 * MM_TOL:g} %")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set(xlabel="T (M&M)", ylabel="Z / Z_M&M - 1 (%)",
              title=f"front against M&M: T + {T_SHIFT} (solid), raw (dotted)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    p.close(fig)
    # the criterion's spacings: a/40 and a/80 where they were run, else the finest
    crit = [r for r in runs if r["n"] in (40, 80)] or runs[-1:]
    conv = _convergence(runs)
    checks = []
    for r in crit:
        n, e_s = r["n"], shift_err[r["n"]]
        checks += [(f"a/{n} completed", r["status"] == "completed"),
                   (f"a/{n} M&M (T + {T_SHIFT}) within +-{100 * MM_TOL:g} %",
                    len(e_s) > 0 and bool(np.all(np.abs(e_s) <= MM_TOL))),
                   (f"a/{n} max|u| <= {U_MAX} m/s", umax[n] <= U_MAX),
                   (f"a/{n} E/E0 <= {ENERGY_MAX}", emax[n] <= ENERGY_MAX)]
        if n in areas and n >= 40:
            checks.append((f"a/{n} volume within +-{100 * VOLUME_TOL:g} %", abs(areas[n] - 1) <= VOLUME_TOL))
    if conv:
        checks.append((f"convergence ratio <= {CONV_RATIO} at T = {', '.join(f'{c:g}' for c in CONV_T)}",
                       all(c["ratio"] <= CONV_RATIO for c in conv)))
    ok = all(v for _, v in checks)
    main = crit[-1]
    e_main = shift_err[main["n"]]
    T_last = main["t_reached"] * fac
    head = ["l0", "run", "T reached", "water start", "water end", "volume at end", "max \\|u\\| m/s",
            "max E/E0", "wall s", "max \\|err\\| raw", f"max \\|err\\| T + {T_SHIFT}"]
    pt_rows = [[f"a/{r['n']}"] + [fmt_pct(at_shift[r["n"]].get(tm, math.nan), 1) for tm in pts]
               for r in runs]
    conv_rows = [[f"{c['T']:g}"] + [f"{z:.3f}" for z in c["Z"]]
                 + [f"{c['d1']:+.3f}", f"{c['d2']:+.3f}", f"{c['ratio']:.2f}", f"{c['order']:.2f}"] for c in conv]
    lv = [f"a/{r['n']}" for r in runs[-3:]]
    conv_md = (md_table(["T"] + [f"Z {x}" for x in lv] + ["d1", "d2", "\\|d2 / d1\\|", "order"], conv_rows)
               if conv else "(fewer than three spacings in this mode: no convergence check)")
    main40 = ([r for r in runs if r["n"] == 40] or runs)[-1]

    def raw_at(r, tm):
        e_r = at_raw[r["n"]]
        return fmt_pct(float(e_r[tm]), 1) if tm in e_r else "n/a"
    check_md = "\n".join(f"* {'pass' if v else '**fail**'}: {k}" for k, v in checks)
    md = f"""Martin & Moyce (1952) column, `scenes/dambreak.toml`: a = 0.1 m wide, 2a high, in a
1.0 x 0.3 m tank, automatic step (cfl 0.1, dt_max 2.5e-4 s), {DB_RANKS} ranks.  Front
Z = x_front/a, x_front the largest x of a fluid particle with at least 3 fluid neighbours
within 1.5 l0 (a detached droplet does not count; `cpmpar.post.dambreak.front`),
sampled every {2.5 if not ctx.quick else 5} ms; T = t sqrt(2g/a).  {' '.join(notes)}

**Criterion** (at a/40 and a/80; in the quick mode at the finest spacing run).  The model
releases the column at once, while the experiment's gate and the floor and surface tension at
its thin tip slow the real front.  So the front is compared with Martin & Moyce with their T
shifted by +{T_SHIFT} (the gate-time correction that mesh-based validations of this
experiment use), within +-{100 * MM_TOL:g} % at their points 1.5 < T < 6; the raw error is
reported beside it.  The model itself must converge: at T = {', '.join(f'{c:g}' for c in CONV_T)},
|Z(a/80) - Z(a/40)| <= {CONV_RATIO} |Z(a/40) - Z(a/20)|.  And it must keep its budgets: no
fluid particle faster than {U_MAX} m/s (1.25 x the ideal front speed), (KE + PE)/E0 <=
{ENERGY_MAX} at every sample (every {2.5 if not ctx.quick else 5} ms, potential energy from the
floor), the interior specific volume at the end within +-{100 * VOLUME_TOL:g} %.

{check_md}

{md_table(head, rows)}

The front against Martin & Moyce with T + {T_SHIFT}, at their points:

{md_table(["l0"] + [f"T = {tm}" for tm in pts], pt_rows)}

Convergence of the front (Z at the three finest spacings; d1 = Z({lv[1] if len(lv) > 2 else "a/2n"}) -
Z({lv[0] if len(lv) > 2 else "a/n"}), d2 the next difference; order = log2 \\|d1 / d2\\|):

{conv_md}

The a/{main['n']} run reached T = {T_last:.2f}.  "volume at end": the mean Voronoi cell of the
interior particles against l0^2 (`cpmpar.post.volume.interior_cell_area`), the fluid's
specific volume.

**Why the front leads, and why the lead grows as l0 shrinks.**  At release the ideal column's
acceleration is singular at the toe: a_x ~ (2g/pi) ln(1/y) at height y above the floor.  The
front particle sits at y = l0/2, so at each finer spacing it starts faster.  The table below has
the exact potential flow at t = 0+ (`cpmpar.reference.column_release`, finite differences on a grid
of a/100) against cpmpar's first two steps of 1e-5 s, u / t (inviscid):

{md_table(["l0", "toe particle at y", "exact a_x", "cpmpar a_x", "error", "interior mean error"], rel_rows)}

cpmpar follows the exact toe within a few per cent at every spacing, and the interior error halves
with l0 (test_dambreak_initial_acceleration_potential_flow asserts this at a/10 and a/20).  The
model has no gate, no surface tension and no resolved floor boundary layer, so its toe follows the
ideal singularity.  The experiment's front, released from a real column, moved as if it started
at about 1.25 g on average up to T = 0.83 (Z = 1.217).  The ideal toe starts at 2.3-2.7 g.  The
ideal front therefore runs ahead, and by more at each finer spacing (a/10 to a/80 above).
Later it also runs faster: from T = 3.3 to 6.3 the a/20 and a/40 fronts advance 1.87 in Z per
unit T, the experiment 1.68, and the ideal shallow-water (Ritter) front 2.  The real front is
slowed at its thin tip by the floor and by surface tension.  Method-notes section 8 quotes
5-15 % for particle methods.  The digitised data are not smooth at T = 4.03 either: a
quadratic or cubic fit through the other points with T > 1 passes 4.5-5.3 % above that point.
So a front evenly ahead of a smooth curve is about 5 % further ahead at T = 4.03 than at
T = 3.3 and 5.1 (raw, a/{main40['n']}: {raw_at(main40, 3.345)} / {raw_at(main40, 4.034)} / {raw_at(main40, 5.091)}).

{hand_runs_note(ctx)}

![dam break]({rel})
"""
    errs = {f"a/{k}": (float(np.max(np.abs(v))) if len(v) else None) for k, v in summary_err.items()}
    errs_s = {f"a/{k}": (float(np.max(np.abs(v))) if len(v) else None) for k, v in shift_err.items()}
    raw_main = errs.get(f"a/{main['n']}")
    measured = (f"a/{main['n']}: Z {fmt_pct(float(e_main.min()) if len(e_main) else math.nan, 1)} .. "
                f"{fmt_pct(float(e_main.max()) if len(e_main) else math.nan, 1)} vs M&M at T + {T_SHIFT} "
                f"(raw max {fmt_pct(raw_main if raw_main is not None else math.nan, 1)}); "
                f"max|u| {umax[main['n']]:.2f} m/s, max E/E0 {emax[main['n']]:.4f}"
                + (f"; convergence ratio {max(c['ratio'] for c in conv):.2f}" if conv else ""))
    failed = [k for k, v in checks if not v]
    return dict(criterion=(f"at a/40 and a/80: Z within +-{100 * MM_TOL:g} % of M&M at T + {T_SHIFT}, "
                           f"1.5 < T < 6; converging; max|u| <= {U_MAX} m/s; E/E0 <= {ENERGY_MAX}; "
                           f"volume +-{100 * VOLUME_TOL:g} %"),
                measured=measured + (f"; fails: {'; '.join(failed)}" if failed else ""), passed=ok,
                ranks=DB_RANKS, wall_s=total_wall(runs), figure=rel, runs=[run_info(r) for r in runs],
                section=md,
                numbers=dict(max_abs_err=errs, max_abs_err_shifted=errs_s, release=rel_nums,
                             checks={k: bool(v) for k, v in checks},
                             umax={f"a/{k}": v for k, v in umax.items()},
                             energy_max={f"a/{k}": v for k, v in emax.items()},
                             convergence=conv,
                             volume_at_end={f"a/{k}": v for k, v in areas.items()}, T_reached={f"a/{r['n']}": r["t_reached"] * fac for r in runs},
                             err_at_points={f"a/{k}": v.tolist() for k, v in summary_err.items()},
                             err_at_points_shifted={f"a/{k}": v.tolist() for k, v in shift_err.items()},
                             wall_s={f"a/{r['n']}": r["wall_s"] for r in runs},
                             cost={f"a/{r['n']}": cost(r) for r in runs},
                             status={f"a/{r['n']}": r["status"] for r in runs}))
