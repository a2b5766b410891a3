"""Layer 4, methods: the real-time methods measured against the references.

Built-in TSM variants (the `tsm_gl` package, on the same layer), variant files, external
renderers through the protocol (external, external_protocol; their outputs checked in
external_checks, their processes supervised in external_process), in-process plugins and the worked
example (examples), behind one interface (registry). Imports point into core, physics, scene,
reference and this layer."""
