"""Layer 2, scene: what is rendered, resolved once.

The strict scene spec and its errors (spec), suites (suite), meshes and their search path
(meshes), the camera and its pixel rays (camera), the closed-form slab scenes (slabs), the
object's optical thickness (validity), starting specs (authoring) and the Case every later stage
takes (case). Imports point into core, physics and this layer."""
