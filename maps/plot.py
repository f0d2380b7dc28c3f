"""Pictures of a built map: states coloured by BSD pattern (thesis Fig. 5.14) and the pattern histogram (Fig. 5.13)."""

from __future__ import annotations

import os

import numpy as np

from maps.atomic import save_figure
from maps.descriptors import N_PATTERNS, bsd_codes, pattern_labels
from maps.location_graph import LocationGraph
from maps.roads import Buildings, RoadNetwork


def pattern_histogram(bsd: np.ndarray) -> np.ndarray:
    """(16,) number of states with each pattern code (:func:`maps.descriptors.bsd_codes`)."""
    return np.bincount(bsd_codes(bsd, "map bits"), minlength=N_PATTERNS)


def plot_map(graph: LocationGraph, target: str | os.PathLike[str], roads: RoadNetwork | None = None,
             buildings: Buildings | None = None, title: str | None = None, lane_offset_m: float = 2.0) -> None:
    """Save the map coloured by BSD pattern beside the 16-pattern histogram.

    Parameters
    ----------
    graph
        The built map.
    target
        PNG (or any matplotlib format) path, written atomically.
    roads, buildings
        Drawn underneath when given.
    title
        Figure title (default: the graph name and size).
    lane_offset_m
        Each state is drawn this far to the right of its road, so the two
        directions of travel are both visible.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection

    codes = bsd_codes(graph.bsd, "map bits")
    hist = np.bincount(codes, minlength=N_PATTERNS)
    colours = plt.get_cmap("tab20")(np.arange(N_PATTERNS) % 20)
    fig, (ax, axh) = plt.subplots(1, 2, figsize=(15, 7), gridspec_kw={"width_ratios": [2.2, 1]})
    if buildings is not None and len(buildings):
        ax.add_collection(PolyCollection([np.asarray(p) for p in buildings.polygons], facecolor="0.85",
                                         edgecolor="0.7", linewidth=0.3, zorder=1))
    if roads is not None and roads.n_edges:
        ax.add_collection(LineCollection(roads.edge_geometry, colors="0.55", linewidths=0.5, zorder=2))
    h = np.radians(graph.heading)
    right = np.column_stack([np.cos(h), -np.sin(h)])  # compass heading: the right-hand normal
    pos = graph.xy + lane_offset_m * right
    size = max(0.3, min(6.0, 4e4 / max(graph.n_states, 1)))
    ax.scatter(pos[:, 0], pos[:, 1], c=colours[codes], s=size, linewidths=0, zorder=3)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title or f"{graph.name}: {graph.n_states} states coloured by BSD pattern [F R B L]")
    labels = pattern_labels()
    axh.bar(np.arange(N_PATTERNS), hist / max(hist.sum(), 1) * 100, color=colours)
    axh.set_xticks(np.arange(N_PATTERNS), labels, rotation=90, family="monospace")
    axh.set_ylabel("states (%)")
    axh.set_xlabel("BSD pattern [front junction, right gap, back junction, left gap]")
    axh.set_title("histogram of the 16 BSD patterns")
    fig.tight_layout()
    save_figure(fig, target, dpi=150)
    plt.close(fig)
