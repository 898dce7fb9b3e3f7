#!/usr/bin/env python3
"""The seed's case: sloshing in a connected tank with a closed air pocket
(scenes/slosh_connected.toml; geometry, pivot and seed Eq. 8's bounds are in its header and
in docs/validation.md).

    mpirun -n 2 python -m mpi4py drivers/slosh.py [--full] [--out DIR]
                                                  [--set SECTION.KEY=VALUE ...]
                                                  [--restart CKPT] [--quiet] [PETSc options]

Default: l0 = 0.01 m, dt = 1e-3 s, 4 s of roll at 3.6493 rad/s (a few minutes on 2 ranks).
``--full`` runs the paper's resolution, l0 = 0.005 m and dt = 5e-4 s (output in
out/slosh_connected_full unless --out is given).  At the end, summary.json holds the
dominant frequency of every pressure probe after t = 3.1 s (output.spectrum_after);
``python -m cpmpar spectrum OUT --probe P_A1 --after 3.1`` writes the power spectrum of the
pocket pressure, and ``python -m cpmpar plot OUT`` the pressure histories.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "scenes", "slosh_connected.toml")
FULL = ["--set", "scene.spacing=0.005", "--set", "time.dt=5e-4"]


def argv_for(args):
    """The `cpmpar run` argument list for this driver's command line."""
    args = list(args)
    extra = []
    if "--full" in args:
        args.remove("--full")
        extra = FULL
        if "--out" not in args:
            extra = extra + ["--out", os.path.join("out", "slosh_connected_full")]
    return ["run", SCENE] + extra + args


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from cpmpar.cli import main
    sys.exit(main(argv_for(sys.argv[1:])))
