#!/usr/bin/env python3
"""Still water in a closed tank: scenes/hydrostatic.toml (depth H = 0.2 m, l0 = H/20, to
t sqrt(g/H) = 20).  The pressure must stay hydrostatic, p = rho g (H - y), and the water still.

    mpirun -n 2 python -m mpi4py drivers/hydrostatic.py [--out DIR] [--set SECTION.KEY=VALUE ...]
                                                        [--restart CKPT] [--quiet] [PETSc options]

e.g. ``--set time.end=0.5 -ppe_ksp_monitor``.  The same as
``python -m cpmpar run scenes/hydrostatic.toml ...``; outputs (default out/hydrostatic) are
described in docs/io.md; probe P_mid should read rho g H / 2 = 981 Pa.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "scenes", "hydrostatic.toml")

if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from cpmpar.cli import main
    sys.exit(main(["run", SCENE] + sys.argv[1:]))
