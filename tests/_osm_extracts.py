"""A tiny hand-made OSM XML extract with known answers."""

from __future__ import annotations

import numpy as np

from maps.geodesy import METRES_PER_DEGREE

LAT0, LON0 = 51.5, -0.1
DLAT = 100.0 / METRES_PER_DEGREE  # ~100 m
DLON = DLAT / np.cos(np.radians(LAT0))


def _node(i: int, de: float, dn: float, **tags: str) -> str:
    tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'<node id="{i}" version="1" lat="{LAT0 + dn * DLAT:.7f}" lon="{LON0 + de * DLON:.7f}">{tg}</node>'


def _way(i: int, refs: list[int], **tags: str) -> str:
    nd = "".join(f'<nd ref="{r}"/>' for r in refs)
    tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'<way id="{i}" version="1">{nd}{tg}</way>'


def crossing_xml() -> str:
    """A + crossing at (LAT0, LON0) with 100 m arms (units: 100 m east/north).

    * way 10, residential: south (5) → centre (1) → north (3); way 14 continues it north to 8,
      so node 3 joins two ways end to end (a cut, not a junction);
    * way 11, residential one-way: centre → bend (7) → east (2);
    * way 12, tertiary ``oneway=-1``: west (4) → centre, travelled centre → west;
    * way 13, a footway (not drivable); two buildings and a building node.
    """
    nodes = [_node(1, 0, 0), _node(2, 1, 0), _node(3, 0, 1), _node(4, -1, 0), _node(5, 0, -1), _node(6, 0.5, 0.5),
             _node(7, 0.5, 0.08), _node(8, 0.05, 1.6), _node(9, 0.3, -0.3, building="yes")]
    b = [(0.1, 0.15), (0.4, 0.15), (0.4, 0.4), (0.1, 0.4)]
    nodes += [_node(100 + k, x, y) for k, (x, y) in enumerate(b)]
    nodes += [_node(110 + k, -x, -y) for k, (x, y) in enumerate(b)]
    ways = [
        _way(10, [5, 1, 3], highway="residential"),
        _way(11, [1, 7, 2], highway="residential", oneway="yes"),
        _way(12, [4, 1], highway="tertiary", oneway="-1"),
        _way(13, [1, 6], highway="footway"),
        _way(14, [3, 8], highway="residential"),
        _way(20, [100, 101, 102, 103, 100], building="yes"),
        _way(21, [110, 111, 112, 113, 110], building="house"),
    ]
    return ("<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\" generator=\"test\">\n"
            + "\n".join(nodes + ways) + "\n</osm>\n")

