"""Studies: scripts that measure one design question on synthetic data and write JSON and a PNG."""
