"""Dense-map trials: the design, its inputs, the filter, runs, scores, plots, sequence files, live streams, viewer."""
