"""What a path-traced reference will cost, from the references already stored: a plan's
estimate in milliseconds instead of a probe's minute per case.

Every stored entry's readable metadata (`KEY.json` beside `KEY.npz`, in the user cache and the
committed references) says what it took: seconds, samples per pixel, passes and resolution.
Its cost per sample is (seconds - passes x PASS_S) / (spp x pixels), PASS_S being a pass's
fixed cost (0.35-0.85 s of Python tracing on these machines). A new reference's rate is taken
from the nearest stored ones, in tiers: the same scene and material (another resolution or
budget), else the same scene, else the same material, else every entry, always of the same
integrator and machine where any exist; within a tier those within 2x of the image's pixel count
where any are (the median; its spread is reported). Such an estimate is coarse (measured within
a factor of 3 of a probe's on this project's scenes); a probe is within 1.5x of the run. A mesh's setup (tables,
grids: tens of seconds on a big mesh) is not in the metadata and is left out, so the plan says
which figures are estimated this way; `--probe` measures the scene itself instead.
"""
from __future__ import annotations

import json
import platform
import statistics
from dataclasses import dataclass
from pathlib import Path

PASS_S = 0.5   # a pass's fixed cost, seconds


@dataclass(frozen=True)
class StoredCost:
    scene: str
    material: str
    integrator: str
    machine: str
    pixels: int
    sample_s: float   # seconds per sample (one sample of one pixel)


def stored_costs(roots: list[Path]) -> list[StoredCost]:
    """Every Mitsuba entry's cost per sample from the metadata copies under `roots` (unreadable
    or incomplete ones skipped)."""
    out = []
    for root in roots:
        if not Path(root).is_dir():
            continue
        for p in Path(root).glob("*.json"):
            try:
                m = json.loads(p.read_text())
                if m.get("renderer") != "mitsuba":
                    continue
                w, h = m["resolution"]
                samples = float(m["spp"]) * int(w) * int(h)
                seconds = float(m["seconds"])
                passes = int(m.get("passes") or 1)
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if samples <= 0 or seconds <= 0:
                continue
            spent = max(seconds - passes * PASS_S, 0.2 * seconds)
            out.append(StoredCost(str(m.get("scene")), str(m.get("material")),
                                  str((m.get("settings") or {}).get("integrator")), str(m.get("machine")),
                                  int(w) * int(h), spent / samples))
    return out


def rate_from_stored(scene, integrator: str, costs: list[StoredCost]) -> dict | None:
    """{spp_s, pass_s, setup_s, how} for `scene` from the nearest tier of `costs`, or None when
    no entry of `integrator` is stored."""
    same = [c for c in costs if c.integrator == integrator]
    here = [c for c in same if c.machine == platform.node()]
    pool = here or same
    if not pool:
        return None
    name, mat = scene.name, scene.medium.name
    tiers = (("the same scene and material", [c for c in pool if c.scene == name and c.material == mat]),
             ("the same scene", [c for c in pool if c.scene == name]),
             (f"{mat} on other scenes", [c for c in pool if c.material == mat]),
             ("every stored reference", pool))
    label, tier = next((lab, t) for lab, t in tiers if t)
    w, h = scene.camera.resolution
    near = [c for c in tier if 0.5 <= c.pixels / (w * h) <= 2.0]   # a pass's costs change with its size
    vals = sorted(c.sample_s for c in (near or tier))
    med = statistics.median(vals)
    where = "this machine's" if here else "other machines'"
    how = (f"{len(vals)} stored reference(s) of {label} ({where} rate{'s' if len(vals) > 1 else ''}: "
           f"{med * 1e6:.3g} us per sample" + (f", spread {vals[0] * 1e6:.3g}-{vals[-1] * 1e6:.3g}" if len(vals) > 1 else "")
           + "; mesh setup not included; --probe measures the scene)")
    return {"spp_s": med * w * h, "pass_s": PASS_S, "setup_s": 0.0, "how": how, "resolution": [w, h]}
