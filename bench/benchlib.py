"""Helpers shared by the bench scripts (no MPI, no cpmpar)."""
import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def save(res, name, out=None, jsonl=True):
    """Append ``res`` as one JSON line to bench/tmp/<name>.jsonl (unless ``jsonl`` is
    false) and, with ``out``, also write it to that file (what run_bench.py reads)."""
    if jsonl:
        os.makedirs(os.path.join(HERE, "tmp"), exist_ok=True)
        with open(os.path.join(HERE, "tmp", f"{name}.jsonl"), "a") as fh:
            fh.write(json.dumps(res, sort_keys=True) + "\n")
    if out:
        with open(out, "w") as fh:
            json.dump(res, fh, sort_keys=True)
