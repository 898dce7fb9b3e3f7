"""Regenerate the key tables under "## Keys" in docs/scenes.md from cpmpar.scene.SCHEMA.

    .venv/bin/python tools/regen_scene_docs.py
"""
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [os.path.join(ROOT, "tests")]
import test_scene  # noqa: E402  (the generator lives next to the test that checks it)

path = os.path.join(ROOT, "docs", "scenes.md")
doc = open(path).read()
start = doc.index("### ", doc.index("## Keys"))
end = doc.index("## An annotated example")
doc = doc[:start] + test_scene.schema_tables() + "\n" + doc[end:]
open(path, "w").write(re.sub(r"\n{3,}", "\n\n", doc))
print("rewrote", path)
