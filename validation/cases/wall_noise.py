"""Case 9: the wall-pressure noise of a dam break that hits the far wall (issue 15's pressure
criterion): scenes/dambreak_wall.toml at H/30 and H/60, 2 ranks, to t sqrt(g/H) = 5."""
import math

import numpy as np

from validation.common import G, md_table, plt, run_info, single_step_spikes, status_line, total_wall

NAME = "wall_noise"
TITLE = "9. Wall-pressure noise of a dam break on the far wall"
H = 0.3                 # column height, m (the scene's)
RHO = 998.2             # water, kg/m^3 (the scene's phase)
WINDOW = (3.0, 5.0)     # t sqrt(g/H): after the impact (at about 2.4)
MEAN_S = 2e-3           # the moving mean the noise is measured against, s
NOISE_MAX = 0.03        # rho g H, at H/30; and smaller at H/60
RGH = RHO * G * H       # the pressure scale, Pa


def moving_mean(t, p, width=MEAN_S):
    """Centred moving mean of p over a window of ``width`` seconds (samples at times t)."""
    lo = np.searchsorted(t, t - width / 2, "left")
    hi = np.searchsorted(t, t + width / 2, "right")
    c = np.concatenate([[0.0], np.cumsum(p)])
    return (c[hi] - c[lo]) / (hi - lo)


def noise(t, p):
    """Over the window, the pressures in rho g H: the noise RMS, the median |residual| (the
    noise between bursts), the share of the residual's square carried by the largest 1 % of
    the samples (the bursts' share), the mean level, the peak, the samples, the single-step
    spikes and the mean step (ms)."""
    tau = t * math.sqrt(G / H)
    m = (tau > WINDOW[0]) & (tau < WINDOW[1])
    if m.sum() < 10:
        return dict(rms=math.nan, median=math.nan, top1=math.nan, mean=math.nan, peak=math.nan,
                    samples=int(m.sum()), spikes=0, dt_ms=math.nan)
    r = (p - moving_mean(t, p))[m]
    sq = np.sort(r * r)[::-1]
    top = max(1, len(sq) // 100)
    total = sq.sum()
    return dict(rms=float(np.sqrt(total / len(sq)) / RGH), median=float(np.median(np.abs(r)) / RGH),
                top1=float(sq[:top].sum() / total) if total > 0 else 0.0,
                mean=float(p[m].mean() / RGH), peak=float(p[m].max() / RGH), samples=int(m.sum()),
                spikes=int(len(single_step_spikes(p[m]))),
                dt_ms=float(np.mean(np.diff(t[m])) * 1e3))


def run(ctx):
    end = WINDOW[1] * math.sqrt(H / G) * 1.01
    levels = [("H/20", 0.015), ("H/30", 0.01)] if ctx.quick else [("H/30", 0.01), ("H/60", 0.005)]
    runs, res = [], []
    for name, l0 in levels:
        r = ctx.run(f"wall_noise_{name.replace('/', '')}", "dambreak_wall.toml",
                    [f"scene.spacing={l0}", f"time.end={end:.4f}", "output.fields_every=0"],
                    ranks=2, measure=("umax",))
        runs.append(r)
        t, cols = r["probes"] if r["probes"] else (np.zeros(0), {})
        p = cols.get("P_wall", np.zeros(0))
        tau = t * math.sqrt(G / H)
        hit = np.flatnonzero(p > 0.1 * RGH)
        n = noise(t, p)
        res.append(dict(level=name, l0=l0, status=r["status"], impact=float(tau[hit[0]]) if len(hit) else math.nan,
                        t=t, tau=tau, p=p, **n))
    fine, coarse = res[-1], res[0]
    ok = (all(q["status"] == "completed" for q in res) and np.isfinite(coarse["rms"])
          and (ctx.quick or coarse["rms"] <= NOISE_MAX) and fine["rms"] < coarse["rms"])
    path, rel = ctx.fig("wall_noise.png")
    plot = plt()
    fig, ax = plot.subplots(figsize=(10, 4.2))
    for q in res:
        if len(q["t"]):
            ax.plot(q["tau"], q["p"] / RGH, lw=0.6, label=f"{q['level']} (l0 = {q['l0']} m)")
    ax.axvspan(*WINDOW, color="0.9", zorder=0, label="noise window")
    ax.set(xlabel="t sqrt(g/H)", ylabel="P_wall / (rho g H)",
           title="Dam break on the far wall (H = 0.3 m, 1.61 m tank): pressure 15 mm above the floor")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plot.close(fig)
    rows = [[q["level"], q["l0"], q["status"], f"{q['impact']:.2f}", q["samples"], f"{q['dt_ms']:.3f}",
             f"{q['rms']:.4f}", f"{q['median']:.4f}", f"{100 * q['top1']:.0f} %", f"{q['mean']:.3f}",
             f"{q['peak']:.2f}", q["spikes"]] for q in res]
    ratio = coarse["rms"] / fine["rms"] if fine["rms"] > 0 else math.nan
    md = f"""`scenes/dambreak_wall.toml` (Lobovsky et al.'s column, H = 0.3 m, 0.6 m long, in a 1.61 m
tank; viscous, the pocket air model), 2 ranks, to t sqrt(g/H) = {WINDOW[1] * 1.01:.2f}. The sensor
P_wall is on the far wall 15 mm above the floor, sampled every step. Noise: the RMS of P_wall
minus its centred {MEAN_S * 1e3:.0f} ms moving mean over {WINDOW[0]:g} < t sqrt(g/H) < {WINDOW[1]:g}
(after the impact), in rho g H = {RGH:.0f} Pa. Criterion: the noise at most
{NOISE_MAX} rho g H at H/30 and smaller at H/60{' (quick mode: smaller at the finer level only)' if ctx.quick else ''}.
No measured record of this case is available in this environment, so the mean level is
reported and not compared. A single-step spike is a sample more than 3 times both its
neighbours. The noise comes in bursts: the median |residual| is the noise between them, and
the bursts' share is the part of the residual's square carried by the largest 1 % of the
samples (docs/free_surface.md traces the bursts to their causes).

{md_table(["level", "l0 (m)", "status", "impact at t sqrt(g/H)", "samples in the window", "mean dt (ms)",
           "noise (rho g H)", "median abs residual (rho g H)", "bursts' share", "mean (rho g H)",
           "peak (rho g H)", "single-step spikes"], rows)}

The noise falls by {ratio:.2f}x from {coarse['level']} to {fine['level']}. Runs: """ + "; ".join(
        f"{q['level']} {status_line(r)}, {r['wall_s']:.0f} s" for q, r in zip(res, runs)) + f""".

![wall_noise]({rel})
"""
    return dict(criterion=f"noise <= {NOISE_MAX} rho g H at H/30, smaller at H/60",
                measured=", ".join(f"{q['level']} {q['rms']:.4f}" for q in res) + " rho g H",
                passed=bool(ok), ranks=2, wall_s=total_wall(runs), figure=rel,
                runs=[run_info(r) for r in runs], section=md,
                numbers={q["level"]: {k: q[k] for k in ("l0", "status", "impact", "rms", "median", "top1", "mean",
                                                         "peak", "samples", "spikes")} for q in res})
