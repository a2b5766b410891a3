"""How the committed references were made:
`python scenes/references/make_references.py SECONDS TARGET_NOISE SCENE[,SCENE] MATERIAL[,MATERIAL]`
e.g. `make_references.py 900 0.02 sphere,u_block Marble,Skin1,Ketchup` (the smooth-dielectric
default scenes) or `make_references.py 200 0.01 sphere_matched,u_block_matched Marble` (index matched).

Renders the Mitsuba references at the scenes' own (small) resolution into this folder (TSMH_CACHE
pointed here), stopping at TARGET_NOISE relative noise or SECONDS, whichever comes first.
"""
import os
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
os.environ["TSMH_CACHE"] = str(here)
sys.path.insert(0, str(here.parent.parent))

from harness import spec  # noqa: E402
from harness.reference import mitsuba  # noqa: E402

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 240.0
target = float(sys.argv[2]) if len(sys.argv) > 2 else 0.01
SCENES = sys.argv[3].split(",") if len(sys.argv) > 3 else ["sphere", "u_block"]
MATERIALS = sys.argv[4].split(",") if len(sys.argv) > 4 else ["Marble", "Skin1", "Ketchup"]
for s in SCENES:
    base = spec.load(here.parent / f"{s}.toml")
    for m in MATERIALS:
        sc = base.with_material(m)
        r = mitsuba.render(sc, mitsuba.Budget(spp=1 << 20, seconds=seconds, target_noise=target,
                                              spp_per_pass=64), progress=False)
        print(s, m, r.sidecar["spp"], f"{r.sidecar['seconds']:.0f}s", f"{r.sidecar['relative_noise']:.3%}",
              r.sidecar.get("beams", {}).get("omitted", {}).get("fraction"), flush=True)
