"""XPBD solver on the material points of a body (docs/deformation.md)."""
