#!/usr/bin/env python3
"""The accuracy-cost study: sweeps of spacing, time step, PPE tolerance, stencil radius and
model choices over the cases with a reference; error against core-seconds.

    .venv/bin/python drivers/accuracy_cost.py --quick          # about 10 minutes on 2 cores
    .venv/bin/python drivers/accuracy_cost.py                  # the full sweeps (hours)
    .venv/bin/python drivers/accuracy_cost.py --quick --only piston sloshing
    .venv/bin/python drivers/accuracy_cost.py --quick --analyse-only   # re-analyse the runs' folders

Writes validation/accuracy_cost_<mode>.csv (every run), docs/accuracy-cost.md,
docs/figures/accuracy_cost.png and the cost model of `cpmpar check` (cpmpar/cost_model.json);
with --only, the CSV, document and figure go to validate_out/accuracy_cost/<mode>/ and the
cost model is left alone.  The runs' folders are validate_out/accuracy_cost/<mode>/runs/.
Each run is a serial process or one under mpirun -n 2 (validation/worker.py).
"""
import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from validation import accuracy_cost as study
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the short sweeps (what make validate runs)")
    ap.add_argument("--only", nargs="+", metavar="CASE", choices=[c.name for c in study.CASES],
                    help="run only these cases")
    ap.add_argument("--reuse", action="store_true", help="keep the finished runs of the same spec")
    ap.add_argument("--analyse-only", action="store_true", help="run nothing; analyse the runs' folders")
    a = ap.parse_args()
    study.main("quick" if a.quick else "full", only=a.only, reuse=a.reuse, analyse_only=a.analyse_only)
