"""Studies: measured answers to design questions, each a command writing JSON and a plot."""
