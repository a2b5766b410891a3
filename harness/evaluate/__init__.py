"""Layer 5, evaluate: how far a method is from a reference, and with what confidence.

Image metrics and their registry, the concavity flags, thresholds and the typed comparison
record. Imports point into the layers below and this one."""
