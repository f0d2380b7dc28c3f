"""Maps: the location graph and the ways to build one (StreetLearn, synthetic, OpenStreetMap, osmnx)."""

from maps.errors import DataError
from maps.location_graph import BACK_JUNCTION, BSD_BIT_NAMES, FRONT_JUNCTION, LEFT_GAP, RIGHT_GAP, LocationGraph
from maps.networkx_io import from_osmnx, to_networkx

__all__ = ["BACK_JUNCTION", "BSD_BIT_NAMES", "DataError", "FRONT_JUNCTION", "LEFT_GAP", "LocationGraph",
           "RIGHT_GAP", "from_osmnx", "to_networkx"]
