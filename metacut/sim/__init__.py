"""Layer 2: numba simulation kernels (solvers, skinning); imports layers 0-1 and numba."""
