"""Meshfree MLS elasticity of the cutting nodes (Müller et al. 2004, corrected), solved by XPBD
(algorithms.md 4.2 and 4.4)."""
