"""Observation sources of a StreetLearn area by name.

``bsd:<net>`` CNN bits of one network, ``bsd:all`` the bits of every network
the area has, ``es:<scale>`` / ``mes:<variant>`` learned embeddings, and
``fused:<a>+<b>[+...]`` several of these at once.
"""

from __future__ import annotations

from maps.errors import DataError
from maps.streetlearn import ObservationTable, StreetLearnArea


def resolve_sources(area: StreetLearnArea, spec: str) -> list[ObservationTable]:
    """The observation tables named by ``spec`` (one per fused component).

    Raises
    ------
    DataError
        If the spec is malformed or names a source the area lacks.
    """
    spec = spec.strip()
    if spec.startswith("fused:"):
        parts = [p for p in spec[len("fused:"):].split("+") if p]
        if len(parts) < 2:
            raise DataError(f"--observations {spec!r}: expected fused:<a>+<b>[+...] with at least two sources")
        return [t for p in parts for t in resolve_sources(area, p)]
    if spec == "bsd:all":
        nets = area.bsd_networks()
        if not nets:
            raise DataError(f"--observations bsd:all: {area.folder} has no bsd_<net>.mat file")
        return [area.observations(f"bsd:{n}") for n in nets]
    return [area.observations(spec)]
