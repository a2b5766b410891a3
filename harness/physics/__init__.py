"""Layer 1, physics: the optics and the transport models, independent of any scene file.

Fresnel and the boundary (optics), the measured materials of Jensen et al. 2001 (materials, with
its data table), the adding-doubling oracle for flat slabs (oracle) and the diffusion profiles
R(r) (profiles). Imports point into core and this layer."""
