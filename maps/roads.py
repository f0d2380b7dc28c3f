"""Road networks and building footprints in a local metric frame: the input to map building.

Both the OpenStreetMap reader (:mod:`maps.osm`) and the synthetic city
(:mod:`maps.synthetic`) produce these; :mod:`maps.sampling` and :mod:`maps.bsd`
turn them into a :class:`maps.location_graph.LocationGraph`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from maps.errors import DataError

JUNCTION_DEFINITIONS: tuple[str, ...] = ("degree", "name", "degree+name", "degree+turn", "ways")


def _next_distinct(g: np.ndarray) -> np.ndarray:
    """The first vertex of polyline ``g`` after ``g[0]`` that differs from it (``g[-1]`` if none)."""
    moved = np.flatnonzero(np.any(g[1:] != g[0], axis=1))
    return g[1 + moved[0]] if moved.size else g[-1]


@dataclass(frozen=True, eq=False)
class RoadNetwork:
    """An undirected road graph with polyline geometry, in metres.

    Attributes
    ----------
    node_xy
        (K, 2) node positions (east, north) in metres.
    edge_u, edge_v
        (M,) end nodes of each road segment.
    edge_geometry
        M polylines, each (P_i, 2) with P_i >= 2, running from node ``edge_u`` to ``edge_v``.
    oneway
        (M,) True where traffic runs only from ``edge_u`` to ``edge_v``.
    to_latlon
        Optional function mapping (n, 2) metric xy to (n, 2) latitude/longitude.
    name
        Area name.
    edge_name
        Optional (M,) street name of each segment (OSM ``name``; ``""`` when unnamed).
    edge_highway
        Optional (M,) road class of each segment (OSM ``highway`` value).
    """

    node_xy: np.ndarray
    edge_u: np.ndarray
    edge_v: np.ndarray
    edge_geometry: list[np.ndarray]
    oneway: np.ndarray
    to_latlon: Callable[[np.ndarray], np.ndarray] | None = None
    name: str = "roads"
    edge_name: Sequence[str] | None = None
    edge_highway: Sequence[str] | None = None

    def __post_init__(self) -> None:
        k = np.asarray(self.node_xy).shape[0]
        m = np.asarray(self.edge_u).shape[0]
        if np.asarray(self.node_xy).shape != (k, 2):
            raise DataError(f"RoadNetwork.node_xy: expected shape (K, 2), got {np.asarray(self.node_xy).shape}")
        if np.asarray(self.edge_v).shape != (m,) or np.asarray(self.oneway).shape != (m,) or len(self.edge_geometry) != m:
            raise DataError("RoadNetwork: edge_u, edge_v, oneway and edge_geometry must have one entry per edge")
        for label, values in (("edge_name", self.edge_name), ("edge_highway", self.edge_highway)):
            if values is not None and len(values) != m:
                raise DataError(f"RoadNetwork.{label}: expected one entry per edge ({m}), got {len(values)}")
        if m and (min(np.min(self.edge_u), np.min(self.edge_v)) < 0 or max(np.max(self.edge_u), np.max(self.edge_v)) >= k):
            raise DataError(f"RoadNetwork: edge end out of range [0, {k})")
        for i, geom in enumerate(self.edge_geometry):
            g = np.asarray(geom)
            if g.ndim != 2 or g.shape[1] != 2 or g.shape[0] < 2:
                raise DataError(f"RoadNetwork.edge_geometry[{i}]: expected a (P>=2, 2) polyline, got {g.shape}")

    @property
    def n_edges(self) -> int:
        """Number of road segments."""
        return int(np.asarray(self.edge_u).shape[0])

    def node_degree(self) -> np.ndarray:
        """(K,) number of road segments meeting at each node (self-loops count twice)."""
        k = np.asarray(self.node_xy).shape[0]
        return np.bincount(np.concatenate([self.edge_u, self.edge_v]), minlength=k)

    def junction_mask(self, definition: str = "degree", min_degree: int = 3, turn_deg: float = 10.0) -> np.ndarray:
        """(K,) True at the nodes that count as junctions under ``definition``.

        Parameters
        ----------
        definition
            ``"degree"``: at least ``min_degree`` segments meet (the default).
            ``"name"``: segments of at least two different street names meet
            (unnamed segments do not count), e.g. a crossing of two streets, or a
            street that changes its name; a junction with only a driveway or the
            two halves of one dual carriageway is not one.
            ``"degree+name"``: either of the two.
            ``"degree+turn"``: at least ``min_degree`` segments meet, or two ways
            meet end to end turning by at least ``turn_deg`` degrees (the
            published StreetLearn code's intersections: nodes shared by two ways,
            a straight continuation filtered out).
            ``"ways"``: every node shared by two or more ways (degree >= 2: a way
            ending where another begins counts; the published code's
            intersections before its turn filter).
        min_degree
            Segments that make a junction by degree.
        turn_deg
            Smallest change of direction at a two-way meeting for ``"degree+turn"``.

        Raises
        ------
        DataError
            On an unknown definition, or ``"name"`` on a network without names.
        """
        if definition not in JUNCTION_DEFINITIONS:
            raise DataError(f"junction definition {definition!r}: expected one of {list(JUNCTION_DEFINITIONS)}")
        deg = self.node_degree()
        by_degree = deg >= min_degree
        if definition == "degree":
            return by_degree
        if definition == "degree+turn":
            return by_degree | self._turning_joins(deg, turn_deg)
        if definition == "ways":
            return deg >= 2
        if self.edge_name is None:
            raise DataError(f"junction definition {definition!r}: the road network {self.name!r} has no street names")
        by_name = self._name_changes()
        return by_name if definition == "name" else by_degree | by_name

    def junction_xy(self, min_degree: int = 3, definition: str = "degree", turn_deg: float = 10.0) -> np.ndarray:
        """(J, 2) positions of junctions (see :meth:`junction_mask`; default: nodes of degree >= ``min_degree``)."""
        return np.asarray(self.node_xy)[self.junction_mask(definition, min_degree, turn_deg)]

    def _name_changes(self) -> np.ndarray:
        """(K,) nodes where segments of two or more distinct non-empty names meet."""
        k = np.asarray(self.node_xy).shape[0]
        assert self.edge_name is not None
        names = np.asarray([str(n) for n in self.edge_name], dtype=object)
        named = names != ""
        if not named.any():
            return np.zeros(k, dtype=bool)
        _, code = np.unique(names[named], return_inverse=True)
        node = np.concatenate([np.asarray(self.edge_u)[named], np.asarray(self.edge_v)[named]])
        pair = np.unique(np.stack([node, np.concatenate([code, code])], axis=1), axis=0)  # (node, name) once
        return np.bincount(pair[:, 0], minlength=k) >= 2

    def _turning_joins(self, deg: np.ndarray, turn_deg: float) -> np.ndarray:
        """(K,) degree-2 nodes (two ways meeting end to end) where the road turns by at least ``turn_deg``."""
        k = len(deg)
        eu, ev = np.asarray(self.edge_u), np.asarray(self.edge_v)
        # direction leaving each node along each incident segment (first / last polyline piece)
        out_dir = np.full((k, 2, 2), np.nan)
        seen = np.zeros(k, dtype=np.int64)
        for e, g in enumerate(self.edge_geometry):
            g = np.asarray(g, dtype=np.float64)
            for node, a, b in ((eu[e], g[0], _next_distinct(g)), (ev[e], g[-1], _next_distinct(g[::-1]))):
                if deg[node] == 2 and seen[node] < 2:
                    out_dir[node, seen[node]] = b - a
                    seen[node] += 1
        two = (deg == 2) & (seen == 2)
        d1, d2 = out_dir[two, 0], out_dir[two, 1]
        cos = np.einsum("ij,ij->i", d1, d2) / np.maximum(np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1),
                                                         1e-12)
        # going straight through, the two leaving directions are opposite: turn = 180° - angle between them
        turn = 180.0 - np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        out = np.zeros(k, dtype=bool)
        out[np.flatnonzero(two)] = turn >= turn_deg
        return out

    def total_length_m(self) -> float:
        """Total length of all road segments in metres."""
        return float(sum(np.linalg.norm(np.diff(g, axis=0), axis=1).sum() for g in self.edge_geometry))


@dataclass(frozen=True, eq=False)
class Buildings:
    """Building footprints as polygons (exterior rings) in metres.

    Attributes
    ----------
    polygons
        Each an (P_i, 2) array of ring vertices (closed or not).
    """

    polygons: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.polygons)
