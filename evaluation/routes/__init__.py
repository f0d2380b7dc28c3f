"""The sparse benchmark: localisation methods over a set of routes (evaluate), their metrics, sources and plots."""
