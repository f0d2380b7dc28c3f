"""Benchmarks: scripts that time the kernels and commands side by side in one run and print the ratios."""
