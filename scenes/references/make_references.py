"""How the committed references were made: `python scenes/references/make_references.py [SECONDS [MATERIALS]]`
(`make_references.py 200` for all of them; Marble was re-rendered with `200 Marble` when the
Russian-roulette depth rule changed its cache key).

Renders the default suite's Mitsuba references at the default scenes' own (small) resolution
into this folder (TSMH_CACHE pointed here), stopping at 1% relative noise or the time budget.
"""
import os
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
os.environ["TSMH_CACHE"] = str(here)
sys.path.insert(0, str(here.parent.parent))

from harness import spec  # noqa: E402
from harness.reference import mitsuba  # noqa: E402

SCENES = ["sphere.toml", "u_block.toml"]
MATERIALS = ["Marble", "Skin1", "Ketchup"]
seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 240.0
if len(sys.argv) > 2:
    MATERIALS = sys.argv[2].split(",")
for s in SCENES:
    base = spec.load(here.parent / s)
    for m in MATERIALS:
        sc = base.with_material(m)
        r = mitsuba.render(sc, mitsuba.Budget(spp=1 << 16, seconds=seconds, target_noise=0.01,
                                              spp_per_pass=64), progress=False)
        print(s, m, r.sidecar["spp"], f"{r.sidecar['seconds']:.0f}s", f"{r.sidecar['relative_noise']:.3%}", flush=True)
