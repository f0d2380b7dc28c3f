"""The map definition: which roads, where the locations go, which nodes are junctions, how the bits are measured.

One :class:`MapDefinition` is what ``build-map`` builds, what ``trial`` and
``localise`` maps are cut from, and what the validation and the studies vary.
Each field is declared once (:mod:`maps.fields`): its flag, help, check and
JSON form all come from that declaration, so ``build-map --junctions name``,
``trial --set map.junctions=name`` and a trial's JSON ``design.map`` name the
same thing.

The defaults are the thesis' definition (every synthetic experiment's and
``build-map``'s); the dense trial's design changes some of them
(``evaluation/dense/chosen_design.json``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.fields import check_settings, setting, settings_dict
from maps.osm import NETWORK_HIGHWAYS
from maps.roads import JUNCTION_DEFINITIONS

#: the bounds of --spacing: locations every 10-15 m (1-2 m for dense maps); beyond MAX a typical road segment
#: between two junctions (50-250 m in a city) gets one location, and below MIN the map is mostly states
MIN_SPACING_M, MAX_SPACING_M = 0.1, 100.0
#: the bounds of --radius: junctions count from 1 m (maps.bsd's min_junction_m), so below MIN no junction bit can be
#: set; beyond MAX the radius reaches past the next junction of a typical road
MIN_RADIUS_M, MAX_RADIUS_M = 1.0, 100.0

_BSD_KEYS = ("junction_radius_m", "junction_search_m", "ray_length_m", "depth_jump_m")


def _positive(v: float) -> bool:
    return v > 0


@dataclass(frozen=True)
class MapDefinition:
    """How a location graph is made from an OpenStreetMap extract (see the module docstring).

    Attributes
    ----------
    spacing_m, radius_m
        Metres between locations along a road, and the BSD search radius.
    network, extra_highways, sidewalks, two_way
        Which roads (:func:`maps.osm.read_osm`), and whether every road may be travelled both ways.
    junctions, junction_turn_deg
        Which road nodes are junctions (:meth:`maps.roads.RoadNetwork.junction_mask`).
    junction_radius_m, junction_search_m, ray_length_m, depth_jump_m
        Options of :func:`maps.bsd.compute_bsd` (None: its default).
    """

    spacing_m: float = setting(10.0, "--spacing", "metres between locations along a road",
                               check=lambda v: MIN_SPACING_M <= v <= MAX_SPACING_M,
                               expected=f"metres in [{MIN_SPACING_M:g}, {MAX_SPACING_M:g}] (locations every 10-15 m, "
                                        "1-2 m for dense maps; beyond 100 m a typical road segment gets one location)")
    radius_m: float = setting(30.0, "--radius", "BSD search radius in metres",
                              check=lambda v: MIN_RADIUS_M <= v <= MAX_RADIUS_M,
                              expected=f"metres in [{MIN_RADIUS_M:g}, {MAX_RADIUS_M:g}] (junctions count from 1 m; "
                                       f"beyond {MAX_RADIUS_M:g} m the radius reaches past the next junction of a "
                                       "typical road)")
    network: str = setting("drive", "--network", "which roads", choices=sorted(NETWORK_HIGHWAYS))
    extra_highways: tuple[str, ...] = setting((), "--extra-highways",
                                              "further OSM highway classes read as roads, comma-separated "
                                              "(e.g. pedestrian)", metavar="CLASSES")
    sidewalks: bool = setting(True, "--sidewalks", "keep the footways tagged sidewalk/crossing/traffic_island "
                                                   "(walk network; --no-sidewalks leaves them out)")
    two_way: bool = setting(False, "--two-way", "let every road be travelled both ways")
    junctions: str = setting("degree", "--junctions",
                             "which road nodes are junctions: degree >= 3, a change of street name, either, "
                             "degree >= 3 plus ways meeting at a turn (the published StreetLearn code), or ways",
                             choices=JUNCTION_DEFINITIONS)
    junction_turn_deg: float = setting(10.0, "--junction-turn",
                                       "smallest turn (degrees) at which two ways meeting end to end make a "
                                       "junction (--junctions degree+turn)",
                                       check=lambda v: 0 <= v < 180, expected="an angle in [0, 180) degrees")
    junction_radius_m: float | None = setting(None, "--junction-radius",
                                              "a junction bit is 1 for a junction within this many metres "
                                              "(default: the radius)", check=_positive,
                                              expected="a positive distance in metres")
    junction_search_m: float | None = setting(None, "--junction-search",
                                              "how far the raw junction distances are searched, metres "
                                              "(default 100)", check=_positive,
                                              expected="a positive distance in metres")
    ray_length_m: float | None = setting(None, "--ray-length",
                                         "length of the gap rays in metres (default: the radius; the published "
                                         "code used 35)", check=_positive, expected="a positive distance in metres")
    depth_jump_m: float | None = setting(None, "--depth-jump",
                                         "also count a depth jump of this many metres between two non-touching "
                                         "buildings as a gap", check=_positive,
                                         expected="a positive distance in metres")

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra_highways", tuple(sorted(str(h) for h in self.extra_highways)))

    def check(self) -> MapDefinition:
        """Raise :class:`~maps.errors.DataError` naming the flag of a bad value; return ``self``."""
        check_settings(self)
        return self

    def osm_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`maps.osm.read_osm` / :func:`maps.osm.read_place`."""
        return {"network": self.network, "extra_highways": self.extra_highways, "sidewalks": self.sidewalks}

    def bsd_options(self) -> dict[str, float]:
        """The :func:`maps.bsd.compute_bsd` options that differ from its defaults."""
        return {k: float(getattr(self, k)) for k in _BSD_KEYS if getattr(self, k) is not None}

    def build_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`maps.build.build_location_graph` besides the roads, spacing and radius."""
        return {"junctions": self.junctions, "junction_turn_deg": float(self.junction_turn_deg), **self.bsd_options()}

    def roads(self, roads: Any) -> Any:
        """``roads`` as this definition travels them (every one-way tag dropped with ``two_way``)."""
        if not self.two_way:
            return roads
        return dataclasses.replace(roads, oneway=np.zeros_like(roads.oneway))

    def cache_options(self) -> dict[str, Any]:
        """What identifies the roads and bits of a map built under this definition (a cache key's part)."""
        return {"network": self.network, "two_way": bool(self.two_way), "extra_highways": list(self.extra_highways),
                "sidewalks": bool(self.sidewalks), "junctions": self.junctions,
                "junction_turn_deg": float(self.junction_turn_deg),
                **{k: v for k, v in sorted(self.bsd_options().items())}}

    def roads_text(self) -> str:
        """The road selection in words (for a graph's ``source``)."""
        extra = f" extra_highways={','.join(self.extra_highways)}" if self.extra_highways else ""
        return (f"network={self.network}{extra}" + ("" if self.sidewalks else " sidewalks=False")
                + (" two_way=True" if self.two_way else ""))

    def as_dict(self) -> dict[str, Any]:
        """The JSON form."""
        return settings_dict(self)
