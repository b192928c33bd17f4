//! Owns the SpacetimeGS 4D Gaussian model and the CPU reference rasterizer (forward and
//! backward).
