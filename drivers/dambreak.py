#!/usr/bin/env python3
"""Dam break of Martin & Moyce (1952): scenes/dambreak.toml (column a x 2a, a = 0.1 m).

    mpirun -n 2 python -m mpi4py drivers/dambreak.py [--out DIR] [--set SECTION.KEY=VALUE ...]
                                                     [--restart CKPT] [--quiet] [PETSc options]

e.g. ``--set scene.spacing=0.01 --set time.end=0.3 -ppe_ksp_monitor``.  The same as
``python -m cpmpar run scenes/dambreak.toml ...``; outputs (default out/dambreak) are
described in docs/io.md.  The front position Z = x/a against T = t sqrt(2g/a) is compared
with Martin & Moyce in tests/test_flow_single_phase.py.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "scenes", "dambreak.toml")

if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from cpmpar.cli import main
    sys.exit(main(["run", SCENE] + sys.argv[1:]))
