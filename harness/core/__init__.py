"""Layer 0, core: what every other layer stands on and that knows nothing of scenes or methods.

Errors, environment settings and budgets, atomic file writes and image files (EXR, PNG), the
checksummed reference cache, the executors, fault injection for the crash tests, and the one rule
for names that become file names. Imports point only into this layer."""
