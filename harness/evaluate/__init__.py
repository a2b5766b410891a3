"""Layer 5, evaluate: how far a method is from a reference, and with what confidence.

Image metrics and their registry, the concavity flags, thresholds and gates, the typed comparison
record, the error split of a method's image (split: approximation against the integral of its own
model, profile, geometry, and geometry by light-path class), rankings (ranking: the best method,
ties, Pareto, yardsticks) and what a scene requires (requirements). Imports point into the layers
below and this one."""
