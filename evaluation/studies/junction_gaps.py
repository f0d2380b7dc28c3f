"""Why our junction bits differ from the published StreetLearn labels: each disagreement put in one class.

At every panorama inside the extract (as ``validate-bsd``), our front/back
junction bits under a map definition are compared with the published ones
(``BSDs``, from an older map and the published code). A *missed* junction
(published 1, ours 0) is put in the first class that explains it:

1. our nearest junction in the quadrant lies just beyond the radius (up to 10 m);
2. the panorama is more than 15 m from every road of our map;
3. a junction appears when service roads and pedestrian ways are roads too;
4. ... when footpaths, cycleways and steps are roads too (walk network, no sidewalks);
5. ... when sidewalks and crossings are roads too (walk network);
6. a node where two ways meet end to end (degree 2) lies there;
7. our map has no road node there at all.

An *extra* junction (published 0, ours 1) is: published sees one just beyond
30 m (up to its 35 m circle); ours is within 5 m (at the panorama itself,
where its quadrant is ill defined); or published sees none within 35 m.
For each class the share of CNN bits that say 1 tells whether the camera
sees a junction there. This is a diagnosis: nothing here is fitted or chosen.

Run::

    python -m evaluation.studies.junction_gaps --dataset ../shared/data/streetlearn/wallstreet5k \\
        --osm ../shared/data/osm/manhattan_lower_financial_district.osm.pbf --json results/junction_gaps.json
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from evaluation.arguments import (
    CommandParser,
    add_setting_arguments,
    existing_dir,
    existing_file,
    non_negative_int,
    output_file,
    settings_from_args,
    text,
)
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.atomic import write_json
from maps.bsd import compute_bsd, junction_distances
from maps.definition import MapDefinition
from maps.errors import DataError
from maps.geodesy import degree_scale
from maps.osm import OsmMap, read_osm
from maps.sampling import sample_locations
from maps.streetlearn import StreetLearnArea

OFF_ROAD_M = 15.0
BEYOND_M = 10.0
AT_PANORAMA_M = 5.0
PUBLISHED_CIRCLE_M = 35.0
PUBLISHED_THRESHOLD_M = 30.0
_BITS = ((0, "front_junction", "dist_front_junction_m"), (2, "back_junction", "dist_back_junction_m"))
# (class, read_osm options of the wider network whose junctions would explain a missed one)
_WIDER = (("junction with a service road or pedestrian way", {"network": "drive_service",
                                                              "extra_highways": ("pedestrian",)}),
          ("junction with a footpath, cycleway or steps", {"network": "walk", "sidewalks": False}),
          ("junction with a sidewalk or crossing", {"network": "walk"}))


def _quadrant_distances(m: OsmMap, latlon: np.ndarray, heading: np.ndarray, definition: str, turn_deg: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    xy = m.projection.to_xy(latlon)
    return junction_distances(xy, heading, m.roads.junction_xy(definition=definition, turn_deg=turn_deg), 100.0, 1.0)


def junction_gaps(dataset: str, osm: str, radius: float = 30.0, observations: str = "bsd:resnet18",
                  road_options: dict[str, Any] | None = None, build_options: dict[str, Any] | None = None,
                  n_examples: int = 5) -> dict[str, Any]:
    """Classify every junction-bit disagreement with the published labels (see the module docstring)."""
    road_options = dict(road_options or {})
    build_options = dict(build_options or {})
    definition = build_options.pop("junctions", "degree")
    turn = float(build_options.pop("junction_turn_deg", 10.0))
    j_radius = float(build_options.get("junction_radius_m", radius))
    area = StreetLearnArea(dataset)
    g = area.graph
    if g.latlon is None:
        raise DataError(f"{dataset}: no coords.csv: the panoramas' lat/lon are needed")
    cnn = area.observations(observations).query
    ours_map = read_osm(osm, **road_options)
    inside = np.flatnonzero(ours_map.contains(g.latlon, radius))
    if inside.size == 0:
        raise DataError(f"{dataset}: no panorama lies inside the extract {ours_map.extent}")
    ll, hd = g.latlon[inside], g.heading[inside]
    xy = ours_map.projection.to_xy(ll)
    ours, raw = compute_bsd(xy, hd, ours_map.roads.junction_xy(definition=definition, turn_deg=turn),
                            ours_map.buildings, radius=radius, **build_options)
    pub = g.bsd[inside]
    road_pts = sample_locations(ours_map.roads, 1.0).xy
    off_road = cKDTree(road_pts).query(xy)[0] > OFF_ROAD_M
    logging.getLogger("maps.osm").setLevel(logging.ERROR)  # the same dropped-geometry warning for every read
    wider = [(name, _quadrant_distances(read_osm(osm, **{**road_options, **opts}), ll, hd, definition, turn))
             for name, opts in _WIDER]
    joins = _quadrant_distances(ours_map, ll, hd, "ways", turn)
    out: dict[str, Any] = {"dataset": area.name, "osm": str(osm), "roads": ours_map.selection,
                           "junctions": definition, "junction_radius_m": j_radius, "observations": observations,
                           "n_panoramas": int(inside.size), "bits": {}}
    for bit, name, key in _BITS:
        side = 0 if bit == 0 else 1
        ours_d = np.nan_to_num(raw[key], nan=np.inf)
        pub_d = np.nan_to_num(np.asarray(g.raw.get(key, np.full(g.n_states, np.nan)))[inside], nan=np.inf)
        missed = (pub[:, bit] == 1) & (ours[:, bit] == 0)
        extra = (pub[:, bit] == 0) & (ours[:, bit] == 1)
        cls = np.full(len(inside), "", dtype=object)
        order = [("our junction just beyond the radius", (ours_d > j_radius) & (ours_d <= j_radius + BEYOND_M)),
                 (f"panorama more than {OFF_ROAD_M:g} m from our roads", off_road)]
        order += [(label, np.nan_to_num(d[side], nan=np.inf) <= j_radius) for label, d in wider]
        order += [("a node where two ways meet end to end", np.nan_to_num(joins[side], nan=np.inf) <= j_radius),
                  ("no road node of our map there", np.ones(len(inside), dtype=bool))]
        _assign(cls, missed, order)
        _assign(cls, extra, [(f"published junction just beyond {PUBLISHED_THRESHOLD_M:g} m",
                              (pub_d > PUBLISHED_THRESHOLD_M) & (pub_d <= PUBLISHED_CIRCLE_M)),
                             (f"our junction within {AT_PANORAMA_M:g} m (at the panorama)", ours_d < AT_PANORAMA_M),
                             (f"published sees none within {PUBLISHED_CIRCLE_M:g} m", ~np.isfinite(pub_d)),
                             ("other", np.ones(len(inside), dtype=bool))])
        out["bits"][name] = {
            "agreement": round(float((ours[:, bit] == pub[:, bit]).mean()), 4),
            "hotspots": hotspots(ll, missed | extra),
            "missed": _summary(missed, cls, cnn[inside, bit], inside, g, ours_d, pub_d, n_examples),
            "extra": _summary(extra, cls, cnn[inside, bit], inside, g, ours_d, pub_d, n_examples),
        }
    return out


def hotspots(latlon: np.ndarray, which: np.ndarray, cell_m: float = 200.0, top: int = 5) -> list[dict[str, Any]]:
    """The ``top`` square cells of ``cell_m`` metres holding the most ``which`` panoramas (and their share there)."""
    scale = degree_scale(float(latlon[:, 0].mean()))
    cell = np.floor(latlon * scale / cell_m).astype(np.int64)
    keys, inv = np.unique(cell, axis=0, return_inverse=True)
    inv = inv.ravel()
    hits = np.bincount(inv, weights=which.astype(float), minlength=len(keys))
    total = np.bincount(inv, minlength=len(keys))
    out = []
    for k in np.argsort(-hits, kind="stable")[:top]:
        centre = (keys[k] + 0.5) * cell_m / scale
        out.append({"lat": round(float(centre[0]), 5), "lon": round(float(centre[1]), 5), "n": int(hits[k]),
                    "of_panoramas": int(total[k]), "share_of_all": round(float(hits[k] / max(which.sum(), 1)), 3)})
    return out


def _assign(cls: np.ndarray, which: np.ndarray, order: list[tuple[str, np.ndarray]]) -> None:
    left = which.copy()
    for label, cond in order:
        hit = left & cond
        cls[hit] = label
        left &= ~hit


def _summary(which: np.ndarray, cls: np.ndarray, cnn_bit: np.ndarray, inside: np.ndarray, g: Any,
             ours_d: np.ndarray, pub_d: np.ndarray, n_examples: int) -> dict[str, Any]:
    def f(v: float) -> float | None:
        return round(float(v), 1) if np.isfinite(v) else None

    classes = []
    for label in dict.fromkeys(cls[which]):
        sel = np.flatnonzero(which & (cls == label))
        classes.append({"class": label, "n": int(sel.size), "cnn_says_1": round(float(cnn_bit[sel].mean()), 3),
                        "examples": [{"index": int(inside[i]), "lat": round(float(g.latlon[inside[i], 0]), 6),
                                      "lon": round(float(g.latlon[inside[i], 1]), 6),
                                      "heading": round(float(g.heading[inside[i]]), 1),
                                      "ours_m": f(ours_d[i]), "published_m": f(pub_d[i])} for i in sel[:n_examples]]})
    classes.sort(key=lambda c: -c["n"])
    return {"n": int(which.sum()), "classes": classes}


@script("python -m evaluation.studies.junction_gaps")
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m evaluation.studies.junction_gaps``: print and write the classification."""
    p = CommandParser(prog="python -m evaluation.studies.junction_gaps", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", type=existing_dir, required=True,
                   help="StreetLearn area folder (coords.csv, graph.mat, bsd_<net>.mat)")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap extract covering the area")
    p.add_argument("--observations", type=text, default="bsd:resnet18",
                   help="CNN bits whose rate of 1s is shown per class")
    p.add_argument("--examples", type=non_negative_int, default=5, help="examples listed per class")
    p.add_argument("--json", type=output_file, required=True, help="write the classification here")
    add_setting_arguments(p, MapDefinition, MapDefinition(), exclude=("spacing_m", "two_way"))
    args = p.parse_args(argv)
    definition, _ = settings_from_args(args, MapDefinition())
    with OutputPlan() as plan:
        plan.declare_args(args)
        r = junction_gaps(args.dataset, args.osm, definition.radius_m, args.observations, definition.osm_options(),
                          definition.build_options(), args.examples)
        write_json(args.json, r)
    print(f"{r['dataset']} ({r['roads']}, junctions {r['junctions']}, radius {r['junction_radius_m']:g} m): "
          f"{r['n_panoramas']} panoramas")
    for name, b in r["bits"].items():
        print(f"  {name}: agreement {100 * b['agreement']:.1f} %; most disagreements in 200 m cells at "
              + ", ".join(f"({h['lat']:.4f}, {h['lon']:.4f}): {h['n']}/{h['of_panoramas']}" for h in b["hotspots"][:3]))
        for kind in ("missed", "extra"):
            print(f"    {kind} ({'published 1, ours 0' if kind == 'missed' else 'published 0, ours 1'}): "
                  f"{b[kind]['n']}")
            for c in b[kind]["classes"]:
                print(f"      {c['n']:5d}  {c['class']:50s} CNN says 1: {100 * c['cnn_says_1']:5.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
