"""The landmark distribution descriptor evaluated: place recognition on image pairs, and LDD inside a filter."""
