"""Light-path classes (config.PATH_CLASSES) as the kernels track them.

A path from the light to the camera crosses the boundary at least twice (in and out). Each side of
a connection (the light side up to the connected vertex, the camera side back from it) keeps
flags: IR after an internal reflection, REENTRY after a reflection off the outside or a second
crossing on that side (each side crosses at least once, so the path crosses more than twice
exactly when one side crosses twice), and CROSSED after its first crossing. A path's class comes
from the two sides' flags together and its number of medium vertices:
reentry > internal_reflection > single (one vertex) / multiple.

The tabled chains' light-side flags come from their event strings (`chain_flags`, on the host);
the walks update theirs event by event (`after_event`, Dr.Jit). Import after the variant is set.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

IR, REENTRY, CROSSED = 1, 2, 4
SINGLE, MULTIPLE, INTERNAL_REFLECTION, REENTRY_CLASS = range(4)


def chain_flags(events: str) -> int:
    """The light-side flags of a tabled chain (its events T, R, O, X from the light: chains.EVENTS)."""
    crossings = events.count("T") + events.count("O")
    return (IR if "R" in events else 0) | (REENTRY if "X" in events or crossings > 1 else 0) | CROSSED


def entry_flags(entry_chains) -> np.ndarray:
    """Per beam-table entry (its chain's planes and events), the light-side flags (uint32)."""
    return np.array([chain_flags(events) for _, events in entry_chains], np.uint32)


def _u(k: int):
    return mi.UInt32(k)


def after_event(flags, inside, refl, where):
    """A side's flags after a surface event on the lanes `where`: met from inside (`inside`) or
    outside, reflected (`refl`) or crossed."""
    crossed = ~refl
    again = crossed & ((flags & CROSSED) != 0)
    add = (dr.select(refl & inside, _u(IR), _u(0)) | dr.select((refl & ~inside) | again, _u(REENTRY), _u(0))
           | dr.select(crossed, _u(CROSSED), _u(0)))
    return dr.select(where, flags | add, flags)


def class_of(flags, vertices):
    """The class index (into PATH_CLASSES) of a path whose two sides' flags OR to `flags` and that
    has `vertices` medium vertices."""
    return dr.select((flags & REENTRY) != 0, _u(REENTRY_CLASS),
                     dr.select((flags & IR) != 0, _u(INTERNAL_REFLECTION),
                               dr.select(vertices == 1, _u(SINGLE), _u(MULTIPLE))))


def routed(value, cls, parts: tuple) -> tuple:
    """`parts` (one array per class) with `value` added to parts[cls] (cls an integer array)."""
    return tuple(p + dr.select(cls == i, value, 0.0) for i, p in enumerate(parts))


def no_parts() -> tuple:
    return tuple(mi.Color3f(0.0) for _ in range(4))
