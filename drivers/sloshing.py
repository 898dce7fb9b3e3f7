#!/usr/bin/env python3
"""Sloshing in a rectangular tank (L = 1.0 m, h = 0.5 m): scenes/sloshing.toml.

Free decay of a first-mode surface by default (linear period T1 = 1.1818 s); with
``--forced`` the tank rolls +-1 deg about the centre of its bottom at 0.9 T1 (the scene's
[motion] table with type = "roll").

    mpirun -n 2 python -m mpi4py drivers/sloshing.py [--forced] [--out DIR]
                      [--set SECTION.KEY=VALUE ...] [--restart CKPT] [--quiet] [PETSc options]

e.g. ``--set scene.spacing=0.025 -ppe_ksp_monitor``.  Without --forced the same as
``python -m cpmpar run scenes/sloshing.toml ...``; outputs (default out/sloshing) are
described in docs/io.md; ``python -m cpmpar spectrum OUT --probe P_left`` gives the period.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "scenes", "sloshing.toml")

if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from cpmpar.cli import main
    args = sys.argv[1:]
    if "--forced" in args:
        args = [a for a in args if a != "--forced"] + ["--set", "motion.type=roll"]
    sys.exit(main(["run", SCENE] + args))
