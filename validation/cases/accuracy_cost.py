"""Case 8: the accuracy-cost study in its quick mode (validation/accuracy_cost.py): every
sweep runs end to end (a run may stop unstable: that is a result of the sweep, reported with
its message), and the cost forecast of `cpmpar check` is within 30 % of the wall time of the
study's own runs.  The tables are in docs/accuracy-cost.md."""
import os

import numpy as np

from validation.common import fmt, md_table

NAME = "accuracy_cost"
TITLE = "8. Accuracy-cost study (quick mode)"


def run(ctx):
    from validation import accuracy_cost as study
    # run_validation.py --quick is a smoke test of the scripts: one case, nothing into docs/
    only = ["still_water"] if ctx.quick else None
    rows, model, fc = study.main("quick", only=only, reuse=ctx.reuse, analyse_only=ctx.analyse_only)
    done = [q for q in rows if q["status"] == "completed"]
    # a run that stopped with the solver's own message (failed, with an error) is a result;
    # one with no result (worker crashed, killed at the time limit) is a failure of the study
    ended = [q for q in rows if q["status"] in ("completed", "failed")]
    errs = np.array([abs(e["err"]) for e in fc]) if fc else np.array([np.inf])
    ok = len(ended) == len(rows) and float(errs.max()) < 0.30
    doc = study.DOC if not only else os.path.join(study.OUT, "quick", "accuracy-cost.md")
    rel = os.path.relpath(doc, os.path.dirname(ctx.doc))
    per_case = []
    for c in study.CASES:
        qs = [q for q in rows if q["case"] == c.name]
        if not qs:
            continue
        best = study.recommend(rows, c.name)
        per_case.append([c.name, len(qs), sum(q["status"] == "completed" for q in qs),
                         f"{sum(q['core_s'] for q in qs):.0f}",
                         best["label"] if best else f"none within {100 * c.target:g} %"])
    md = f"""The quick mode of the accuracy-cost study: one-at-a-time sweeps of the spacing, the time
step, the PPE tolerance, the stencil radius and the model choices over the cases with a
reference.  The tables, orders and recommendations: [accuracy-cost.md]({rel}).

{md_table(["case", "runs", "completed", "core-s", "cheapest run within the target"], per_case)}

Cost forecast of `cpmpar check` on these runs: median |error| {fmt(100 * float(np.median(errs)), '.2g')} %,
max {fmt(100 * float(errs.max()), '.2g')} % (criterion: below 30 %).
"""
    unstable = [f"{q['case']} {q['label']} (t = {q['t_reached']:.3g} s)" for q in rows if q["status"] == "failed"]
    md += ("\nRuns that stopped unstable: " + "; ".join(unstable) + ".\n") if unstable else ""
    return dict(criterion="every run ends (completed, or stopped with its message); forecast error < 30 %",
                measured=f"{len(done)}/{len(rows)} runs completed, {len(unstable)} stopped unstable; "
                         f"forecast max error {fmt(100 * float(errs.max()), '.2g')} %",
                passed=bool(ok), ranks="1-2", wall_s=float(sum(q["wall_s"] for q in rows)), figure=None,
                runs=[], section=md, numbers=dict(forecast_median=float(np.median(errs)),
                                                  forecast_max=float(errs.max()), runs=len(rows),
                                                  completed=len(done)))
