"""Rankings over one case's records: the best method under each metric (ties within the
reference's noise floor, and what would separate the top two), where the metrics disagree, the
Pareto front of frame time against FLIP, and the methods worse than a yardstick."""
from __future__ import annotations

import math

from harness.evaluate import metric_registry


def duration_text(secs: float) -> str:
    """Seconds in words a plan can print: `45 s`, `6.9 min`, `3.1 h`."""
    return f"{secs / 3600:.1f} h" if secs > 3600 else f"{secs / 60:.1f} min" if secs > 120 else f"{secs:.0f} s"


BEST_METRICS = ("flip", "rel_rmse", "signed", "ssim")

YARDSTICK_METRICS = ("flip", "signed", "rel_rmse")


def yardstick_notes(records: list[dict]) -> list[dict]:
    """Per scene x material with a yardstick (`lambert`: a diffuse surface, no subsurface
    transport): each method that is worse than it beyond the reference's noise floor, under each
    of YARDSTICK_METRICS, as {scene, material, method, yardstick, worse_by: {metric: (method's,
    yardstick's)}, text}. A method listed here is worse, on that case, than no subsurface model."""
    out = []
    for key in dict.fromkeys((r["scene"], r["material"]) for r in records):
        case = [r for r in records if (r["scene"], r["material"]) == key]
        for y in (r for r in case if r.get("method_kind") == "yardstick"):
            for r in case:
                if r.get("method_kind") == "yardstick":
                    continue
                worse = {}
                for m in YARDSTICK_METRICS:
                    v, w = r.get(m), y.get(m)
                    if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in (v, w)):
                        continue
                    margin = metric_registry.noise_margin(m, r.get(f"noise_floor_{m}"))
                    if (v - w if metric_registry.higher_is_worse(m) else w - v) > margin:
                        worse[m] = (v, w)
                if worse:
                    what = ", ".join(f"{m} {v:.3f} against {w:.3f}" for m, (v, w) in worse.items())
                    out.append({"scene": key[0], "material": key[1], "method": r["variant"], "yardstick": y["variant"],
                                "worse_by": worse,
                                "text": f"{key[0]}/{key[1]}: {r['variant']} is worse than the {y['variant']} yardstick "
                                        f"(a diffuse surface, no subsurface transport) by {what}, beyond the "
                                        "reference's noise floor"})
    return out


def best_methods(records: list[dict]) -> list[dict]:
    """Per scene x material and metric: the most accurate method(s). Methods within the
    reference's noise floor of the best are tied with it (a difference the reference cannot
    see is not a ranking). The FLIP row notes where FLIP's best and the signed error's or
    relative RMSE's best do not overlap (brightness can game FLIP)."""
    out = []
    groups: dict = {}
    for r in records:
        groups.setdefault((r["scene"], r["material"]), []).append(r)
    for (scene, mat), rs in groups.items():
        rows = {}
        for m in BEST_METRICS:
            vals = [(x["variant"], x.get(m)) for x in rs if isinstance(x.get(m), (int, float))]
            if not vals:
                continue
            hi = metric_registry.higher_is_worse(m)
            best = min(v for _, v in vals) if hi else max(v for _, v in vals)
            floor = next((x.get(f"noise_floor_{m}") for x in rs if isinstance(x.get(f"noise_floor_{m}"), (int, float))),
                         0.0)
            margin = metric_registry.noise_margin(m, floor)
            tied = [n for n, v in vals if abs(v - best) <= margin]
            rows[m] = {"scene": scene, "material": mat, "metric": m, "best": tied, "value": best, "floor": floor,
                       "methods": len(vals)}
            if len(tied) > 1:
                rows[m]["separate"] = samples_to_separate(vals, tied, best, margin, rs)
            if m == "signed":   # the largest |signed| ranks; the page shows the signs per channel
                top = next(x for x in rs if x.get(m) == best)
                rows[m]["signed_rgb"] = top.get("signed_rel_error")
                rows[m]["signed_rgb_stderr"] = top.get("signed_rel_error_stderr")
        if "flip" in rows:
            for other in ("signed", "rel_rmse"):
                if other in rows and not set(rows["flip"]["best"]) & set(rows[other]["best"]):
                    rows["flip"]["disagree"] = (f"FLIP ranks {', '.join(rows['flip']['best'])} best, "
                                                f"{other} ranks {', '.join(rows[other]['best'])} best: the metrics "
                                                "disagree (FLIP can reward a brighter image)")
                    break
        out += list(rows.values())
    return out


def samples_to_separate(vals: list, tied: list, best: float, margin: float, rs: list[dict]) -> dict:
    """What would separate the top two of a tie: the reference's noise margin falls as
    1 / sqrt(spp), so the best and the nearest tied value (difference d) separate at about
    spp x (margin / d)^2 samples, and at the same rate in about seconds x (margin / d)^2.
    {between, spp, seconds, text}; spp None when the two are equal (no budget separates them)."""
    ref = next((x for x in rs if isinstance(x.get("reference_spp"), (int, float))), {})
    spp, secs = ref.get("reference_spp"), ref.get("reference_seconds")
    top = next(n for n, v in vals if v == best)
    runner, d = min(((n, abs(v - best)) for n, v in vals if n in tied and n != top), key=lambda t: t[1])
    if d <= 0 or not spp or margin <= 0:
        return {"between": [top, runner], "spp": None, "seconds": None,
                "text": f"{top} and {runner} are equal here: no reference budget separates them"}
    f = (margin / d) ** 2
    need = int(math.ceil(spp * f))
    t = float(secs) * f if isinstance(secs, (int, float)) else None
    return {"between": [top, runner], "spp": need, "seconds": t,
            "text": f"separating {top} from {runner} (difference {d:.3g}, floor {margin:.3g}) needs about {need:,} "
                    f"reference spp ({f:.1f}x the {int(spp):,} rendered" + (f", about {duration_text(t)}" if t else "") + ")"}


def mark_rank_disagreement(recs: list[dict]) -> None:
    """Set `rank_disagreement` on each record of one scene x material: the metrics under which
    its rank differs from its FLIP rank (ranks count the methods better beyond the noise floor),
    or None when they agree."""
    def ranks(m):
        hi = metric_registry.higher_is_worse(m)
        out = {}
        for r in recs:
            v = r.get(m)
            margin = metric_registry.noise_margin(m, r.get(f"noise_floor_{m}"))
            if not isinstance(v, (int, float)):
                continue
            out[r["variant"]] = sum(1 for o in recs if isinstance(o.get(m), (int, float)) and
                                    ((o[m] < v - margin) if hi else (o[m] > v + margin)))
        return out

    rk = {m: ranks(m) for m in ("flip", "signed", "rel_rmse")}
    for r in recs:
        f = rk["flip"].get(r["variant"])
        dis = [m for m in ("signed", "rel_rmse") if f is not None and rk[m].get(r["variant"]) not in (None, f)]
        r["rank_disagreement"] = ({m: {"flip_rank": f + 1, "rank": rk[m][r["variant"]] + 1} for m in dis}
                                  if dis and len(recs) > 1 else None)


def mark_pareto(recs: list[dict], cost: str = "frame_ms", error: str = "flip") -> None:
    """Set `pareto_optimal` on each record: no other record of the list is at least as fast and
    at least as accurate and strictly better in one (frame ms vs FLIP against the reference).
    Differences within the reference's FLIP noise floor count as ties."""
    for r in recs:
        c, e = r.get(cost), r.get(error)
        if c is None or e is None:
            r["pareto_optimal"] = None
            continue
        floor = r.get("noise_floor_flip") or 0.0
        dominated = False
        for o in recs:
            oc, oe = o.get(cost), o.get(error)
            if o is r or oc is None or oe is None:
                continue
            if oc <= c and oe <= e + floor and (oc < c or oe < e - floor):
                dominated = True
                break
        r["pareto_optimal"] = not dominated
