"""A small hand-made OSM extract (XML) with known junction, name and road-class features, for map-definition tests.

Layout (metres east, north of the origin): a 3 × 3 grid of 100 m blocks --
avenues ``Avenue 0..3`` run north, streets ``Street 0..3`` run east -- each
way cut at every crossing. ``Avenue 1`` changes its name to ``Upper Avenue``
half-way along its northernmost block (a degree-2 node at (100, 250)). A
zig-zag ``Zig Road`` leaves the south-east corner eastwards as four ways
meeting at turns of about 41°. A ``highway=pedestrian`` way crosses the
south-west block from (0, 50) to (100, 50); a sidewalk footway runs beside
``Street 3``. Every block holds one building inset 12 m from the
centrelines, split by a 10 m gap in the middle of its south side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

R_EARTH = 6_371_008.8


class _Writer:
    def __init__(self, lat0: float, lon0: float) -> None:
        self.lat0, self.lon0 = lat0, lon0
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self._ids: dict[tuple[float, float], int] = {}
        self._next_way = 1

    def node(self, x: float, y: float) -> int:
        key = (round(x, 3), round(y, 3))
        if key not in self._ids:
            i = len(self._ids) + 1
            lat = self.lat0 + np.degrees(y / R_EARTH)
            lon = self.lon0 + np.degrees(x / (R_EARTH * np.cos(np.radians(self.lat0))))
            self._ids[key] = i
            self.nodes.append(f'<node id="{i}" version="1" lat="{lat:.8f}" lon="{lon:.8f}"/>')
        return self._ids[key]

    def way(self, pts: list[tuple[float, float]], **tags: str) -> None:
        refs = [self.node(x, y) for x, y in pts]
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        self.ways.append(f'<way id="{self._next_way}" version="1">{nd}{tg}</way>')
        self._next_way += 1

    def xml(self) -> str:
        return ("<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\" generator=\"test\">\n"
                + "\n".join(self.nodes + self.ways) + "\n</osm>\n")


def city_xml(lat0: float = 40.70, lon0: float = -74.00) -> str:
    """The extract described in the module docstring, as OSM XML centred near (lat0, lon0)."""
    w = _Writer(lat0, lon0)
    for i in range(4):
        x = 100.0 * i
        for j in range(3):
            if i == 1 and j == 2:  # the name change half-way along Avenue 1's last block
                w.way([(x, 200.0), (x, 250.0)], highway="residential", name="Avenue 1")
                w.way([(x, 250.0), (x, 300.0)], highway="residential", name="Upper Avenue")
                continue
            mid = [(x, 50.0)] if j == 0 and i < 2 else []  # where Plaza Walk meets the avenue
            w.way([(x, 100.0 * j), *mid, (x, 100.0 * (j + 1))], highway="residential", name=f"Avenue {i}")
    for j in range(4):
        y = 100.0 * j
        for i in range(3):
            w.way([(100.0 * i, y), (100.0 * (i + 1), y)], highway="secondary", name=f"Street {j}")
    zig = [(300.0, 0.0), (340.0, 35.0), (380.0, 0.0), (420.0, 35.0), (460.0, 0.0)]
    for a, b in zip(zig[:-1], zig[1:]):
        w.way([a, b], highway="residential", name="Zig Road")
    w.way([(0.0, 50.0), (100.0, 50.0)], highway="pedestrian", name="Plaza Walk")
    w.way([(0.0, 306.0), (300.0, 306.0)], highway="footway", footway="sidewalk")
    for i in range(3):
        for j in range(3):
            x0, y0, x1, y1 = 100.0 * i + 12, 100.0 * j + 12, 100.0 * (i + 1) - 12, 100.0 * (j + 1) - 12
            if i == 0 and j == 0:  # the plaza block: two buildings either side of Plaza Walk
                w.way([(x0, y0), (x1, y0), (x1, 38.0), (x0, 38.0), (x0, y0)], building="yes")
                w.way([(x0, 62.0), (x1, 62.0), (x1, y1), (x0, y1), (x0, 62.0)], building="yes")
                continue
            mid = (x0 + x1) / 2
            w.way([(x0, y0), (mid - 5, y0), (mid - 5, y1), (x0, y1), (x0, y0)], building="yes")
            w.way([(mid + 5, y0), (x1, y0), (x1, y1), (mid + 5, y1), (mid + 5, y0)], building="yes")
    return w.xml()


def write_city(path: Path, lat0: float = 40.70, lon0: float = -74.00) -> Path:
    """Write :func:`city_xml` to ``path``."""
    path.write_text(city_xml(lat0, lon0))
    return path
