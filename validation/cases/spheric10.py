"""Case 4: SPHERIC Test 10 (low filling, roll 4 deg), scenes/spheric10.toml as it is, 2 ranks:
no blow-up, and the sensor-1 pressure peak of each excitation period."""
import math

import numpy as np

from validation.common import G, fmt, log_steps, md_table, plt, run_info, single_step_spikes, status_line

NAME = "spheric10"
TITLE = "4. SPHERIC Test 10"


def hand_runs_note(ctx):
    """The sentence that points at the splash kicks measured before numerics.surface_diagonal."""
    return ("The splash kicks that this criterion caught before `numerics.surface_diagonal` are in\n"
            f"[validation_hand_runs.md]({ctx.hand_runs('spheric-test-10')}).")


def run(ctx):
    Tex, h = 1.6295, 0.093
    ov = ["output.fields_every=0"] + (["scene.spacing=0.0186", "time.end=0.5"] if ctx.quick else [])
    r = ctx.run("spheric10", "spheric10.toml", ov, ranks=2, measure=("umax",))
    t, cols = r["probes"] if r["probes"] else (np.zeros(0), {})
    s1 = cols.get("sensor1", np.zeros(0))
    u = r["rec"].get("umax", np.zeros(0))
    umax = float(u.max()) if len(u) else math.nan
    finite = bool(len(t) and all(np.all(np.isfinite(v)) for v in cols.values()))
    peaks = []
    for k in range(int(math.ceil(r.get("end", 4.8885) / Tex - 1e-9))):
        m = (t >= k * Tex) & (t < (k + 1) * Tex)
        if np.any(m):
            i = np.argmax(s1[m])
            j = np.flatnonzero(m)[i]
            peaks.append(dict(period=k + 1, p_max=float(s1[m][i]), t_max=float(t[m][i]),
                              p_min=float(s1[m].min()), t0=k * Tex, t1=float(min((k + 1) * Tex, t[-1])),
                              p_prev=float(s1[j - 1]) if j > 0 else math.nan,
                              p_next=float(s1[j + 1]) if j + 1 < len(s1) else math.nan))
    # issue 15's count: samples more than 3x both neighbours, and those above rho g h
    spk = single_step_spikes(s1)
    rgh = 998.2 * G * h
    spk_big = spk[np.abs(s1[spk]) > rgh]
    # the step history from the progress lines of log.txt (every 5 s of wall time): with the
    # automatic step dt = cfl l0 / max|u| below dt_max, so it also gives max|u| when the
    # worker's own record is missing (a run killed before it wrote worker.npz)
    lt, ldt = log_steps(r["out"])
    cfl, l0 = 0.2, r.get("l0") or 0.0062
    dt_min_t = (float(ldt.min()), float(lt[np.argmin(ldt)])) if len(ldt) else None
    if not np.isfinite(umax) and len(ldt):
        umax = float((cfl * l0 / ldt).max())
    stop_note = ("The run was stopped by hand (SIGTERM) at that point: the validation's time budget was spent, "
                 "and with the automatic step down to about 1e-5 s the rest of the third period would have "
                 "taken about an hour more (log.txt ETA).  " if r["status"] == "stopped" else "")
    # three times the shallow-water front speed 2 sqrt(g h): the jet that runs up the left wall
    # when the bore hits it moves at about 2.3 times the bore's speed (2.3 -> 5.3 m/s at
    # t = 2.21 s); a one-step kick of a splash particle exceeds it
    ulim = 6 * math.sqrt(G * h)
    if len(u):
        i = np.flatnonzero(u > ulim)
        t_over = float(r["rec"]["t"][i[0]]) if len(i) else None
    else:
        i = np.flatnonzero(cfl * l0 / ldt > ulim) if len(ldt) else []
        t_over = float(lt[i[0]]) if len(i) else None     # to the 5 s of wall time between log lines
    ok = r["status"] == "completed" and finite and umax < ulim
    path, rel = ctx.fig("spheric10.png")
    p = plt()
    fig, axs = p.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    ax = axs[0]
    if len(ldt):
        axs[1].semilogy(lt, ldt, ".-", label="time step (log.txt)")
        axs[1].semilogy(lt, np.minimum(cfl * l0 / ldt, 1e3), ".-", label="cfl l0 / dt (= max|u| when dt < dt_max), m/s")
    if len(u):
        axs[1].semilogy(r["rec"]["t"], u, lw=0.7, label="max |u| of the fluid, m/s")
    axs[1].axhline(ulim, color="r", ls="--", lw=0.8, label="6 sqrt(g h)")
    axs[1].set(xlabel="t (s)")
    axs[1].legend(fontsize=7)
    if len(t):
        ax.plot(t, s1, lw=0.7, label="sensor 1 (left wall, y = 0.093 m)")
        full = [q for q in peaks if q["t1"] >= q["period"] * Tex - 1e-6]
        ax.plot([q["t_max"] for q in full], [q["p_max"] for q in full], "rv", label="peak per (whole) period")
    for k in range(len(peaks) + 1):
        ax.axvline(k * Tex, color="k", lw=0.4, ls=":")
    ax.set(xlabel="t (s)", ylabel="gauge pressure (Pa)",
           title="SPHERIC Test 10, low filling, roll 4 deg, T = 1.6295 s")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    p.close(fig)
    rows = [[q["period"], f"{q['t0']:.3f} - {q['t1']:.3f}"
             + (" (part)" if q["t1"] < (q["period"]) * Tex - 1e-6 else ""),
             f"{q['t_max']:.3f}", f"{q['p_max']:.0f}", f"{q['p_prev']:.0f} / {q['p_next']:.0f}",
             f"{q['p_min']:.0f}"] for q in peaks]
    md = f"""SPHERIC Test 10 (Souto-Iglesias et al.), `scenes/spheric10.toml` as it is: 0.900 x 0.508 m
tank, water 0.093 m deep, rolled +-4 deg about the centre of its bottom with period 1.6295 s
(0.5 s ramp), l0 = h/15 = 0.0062 m, cfl 0.2, dt_max 1e-3 s, three excitation periods, 2 ranks.
No experimental pressure file is available in this environment, so the history is plotted and
the peaks are reported, not compared.  Criterion: no blow-up (the run completes, every probe
value finite, max\\|u\\| < 6 sqrt(g h) = {ulim:.2f} m/s: three times the shallow-water front
speed 2 sqrt(g h), because the jet that runs up the left wall when the bore hits it moves at about
2.3 times the bore's speed: 2.3 -> 5.3 m/s at t = 2.21 s in a diagnostic run).  {hand_runs_note(ctx)}
The sensor-1 peaks are not filtered; the table gives the samples
before and after each (a peak whose neighbours read a few hundred Pa is a single-step spike).
Sensor 1 has {len(spk)} single-step spikes (a sample more than 3 times both its neighbours),
{len(spk_big)} of them above rho g h = {rgh:.0f} Pa{f", the largest {np.abs(s1[spk_big]).max():.0f} Pa" if len(spk_big) else ""}.

Run: {status_line(r)}; particles {r.get('counts')}; wall time {r['wall_s']:.0f} s;
{stop_note}max\\|u\\| over the run {fmt(umax)} m/s; all probe values finite: {finite}; smallest automatic
step {'n/a' if not dt_min_t else f"{dt_min_t[0]:.3g} s (at t = {dt_min_t[1]:.3f} s; cfl l0 / dt = {cfl * l0 / dt_min_t[0]:.3g} m/s)"}.
{'' if t_over is None else f"max|u| first exceeded 6 sqrt(g h) at t = {t_over:.3f} s"
 + ("" if len(u) else " (from the time steps of log.txt, which has a line every 5 s of wall time)") + "."}

{md_table(["excitation period", "window (s)", "t of peak (s)", "sensor-1 peak (Pa)",
           "the samples before / after it (Pa)", "sensor-1 min (Pa)"], rows)}

![spheric10]({rel})
"""
    return dict(criterion="no blow-up (completes, finite, max|u| < 6 sqrt(gh))",
                measured=f"{r['status']} at t = {r['t_reached']:.3g} s, max\\|u\\| {fmt(umax)} m/s"
                         + ("" if t_over is None else f" (> 6 sqrt(gh) from t = {t_over:.2f} s)")
                         + ", sensor-1 peak per period " + ", ".join(
                             f"{q['p_max']:.0f}" + ("" if q["t1"] >= q["period"] * Tex - 1e-6 else " (part)")
                             for q in peaks) + " Pa",
                passed=bool(ok), ranks=2, wall_s=r["wall_s"], figure=rel, runs=[run_info(r)], section=md,
                numbers=dict(umax=umax, peaks=peaks, finite=finite, t_over=t_over, dt_min=dt_min_t,
                             spikes=int(len(spk)), spikes_above_rho_g_h=int(len(spk_big))))

