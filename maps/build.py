"""Road network + buildings → :class:`maps.location_graph.LocationGraph` (sampling, then BSD)."""

from __future__ import annotations

from typing import Any

import numpy as np

from maps.bsd import compute_bsd
from maps.location_graph import LocationGraph
from maps.memory import build_nbytes, check_fits, release_free_memory
from maps.roads import Buildings, RoadNetwork
from maps.sampling import count_states, sample_locations


def build_location_graph(roads: RoadNetwork, buildings: Buildings, spacing: float = 10.0, radius: float = 30.0,
                         allow_uturns: bool = False, uturn_at_dead_ends: bool = True, name: str | None = None,
                         source: str = "", progress: bool = False, junctions: str = "degree",
                         junction_turn_deg: float = 10.0, **bsd_options: Any) -> LocationGraph:
    """Sample states every ``spacing`` metres and label each with its BSD.

    Parameters
    ----------
    roads, buildings
        The map, in one metric frame.
    spacing
        Distance between locations along a road, metres.
    radius
        BSD search radius, metres.
    allow_uturns, uturn_at_dead_ends
        See :func:`maps.sampling.sample_locations`.
    name
        Area name (default: ``roads.name``).
    source
        Provenance string stored in the graph; the parameters are appended.
    progress
        Show progress bars on the slow steps.
    junctions, junction_turn_deg
        Which road nodes are junctions (``definition`` and ``turn_deg`` of
        :meth:`maps.roads.RoadNetwork.junction_mask`; default: degree >= 3).
    **bsd_options
        Further keyword arguments of :func:`maps.bsd.compute_bsd`.

    Returns
    -------
    LocationGraph
        With ``raw`` holding the BSD measurements plus ``edge_id``, ``offset_m``
        and ``direction`` of each state, and ``latlon`` when ``roads.to_latlon`` is set.

    Raises
    ------
    DataError
        If the map would not fit in the memory available (checked before any
        state is made; see :mod:`maps.memory`), or on bad input.
    """
    n_states = count_states(roads, spacing)
    check_fits(build_nbytes(n_states), f"{name or roads.name}: map of {n_states:,} states at {spacing:g} m")
    states = sample_locations(roads, spacing, allow_uturns=allow_uturns, uturn_at_dead_ends=uturn_at_dead_ends)
    junction_xy = roads.junction_xy(definition=junctions, turn_deg=junction_turn_deg)
    bits, raw = compute_bsd(states.xy, states.heading, junction_xy, buildings, radius=radius,
                            progress=progress, **bsd_options)
    raw = dict(raw)
    raw["edge_id"] = states.edge_id.astype(np.float64)
    raw["offset_m"] = states.offset_m
    raw["direction"] = states.direction.astype(np.float64)
    params = f"spacing={spacing:g} radius={radius:g} allow_uturns={allow_uturns}"
    if junctions != "degree":
        params += f" junctions={junctions}" + (f" junction_turn_deg={junction_turn_deg:g}"
                                               if junctions == "degree+turn" else "")
    if bsd_options:
        params += " " + " ".join(f"{k}={v}" for k, v in sorted(bsd_options.items()))
    graph = LocationGraph(xy=states.xy, heading=states.heading, succ_indptr=states.succ_indptr,
                          succ_indices=states.succ_indices, bsd=bits, latlon=states.latlon, raw=raw,
                          name=name or roads.name, source=f"{source} [{params}]".strip())
    del states, bits, raw
    release_free_memory(n_states)  # the ray casting's and sampling's scratch
    return graph
