"""Layer 3, reference: the two references the TSM is measured against: Mitsuba 3 volumetric path tracing (the
physics) and the exact dipole integral (the TSM's own model without its discretisation).
Imports point into core, physics, scene and this layer."""
