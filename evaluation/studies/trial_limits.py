"""What limits the dense trial on an area, measured against our map (issue 11): the diagnostics behind the design.

On the development area (never used to fit anything; its bits' models are
fitted on the other area) this measures:

* **junction geometry** — for consecutive panoramas of the test routes, how
  often the dense state matched to the second is not reachable from the one
  matched to the first along the roads (a turn taken across a wide junction,
  before the centrelines' node), with and without junction areas;
* **lateral offsets** — the panoramas' signed distance across the road from
  their matched state (a lane is not the centreline), on one-way and two-way
  roads: the floor of the across-road error of any on-road estimate;
* **heading-change tails** — how far the change of the panoramas' headings
  between observations departs from the map's change between the matched states;
* **CNN error structure** — each bit's error rate and its rate after an error
  at the previous panorama (errors come in runs), and a control run: the same
  routes with our map's bits flipped *independently* at the CNN's per-bit
  error rates, through the same filter, against the real CNN bits.

Run::

    python -m evaluation.studies.trial_limits \\
        --dataset ../shared/data/streetlearn/unionsquare5k --osm ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --calibrate-on ../shared/data/streetlearn/wallstreet5k \\
            ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --json results/trial_limits.json
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from evaluation.arguments import CommandParser, cache_dir, existing_dir, existing_file, existing_path, output_file
from evaluation.dense.design import CHOSEN, TrialSetup
from evaluation.dense.inputs import TrialInputs, default_cache_dir, matched_states, prepare
from evaluation.dense.run import run_trial
from evaluation.dense.scores import headline
from evaluation.dense.sequence import TrialSequence
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from mapfilter import OdometryMotion
from maps.atomic import write_json
from maps.geodesy import degree_scale


def _route_pairs(inputs: TrialInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first panorama, second panorama, their matched states (2, n)) of consecutive test-route panoramas."""
    match = matched_states(inputs.area, inputs.dense)
    routes = inputs.area.test_routes[inputs.routes.route_ids]
    a, b = routes[:, :-1].ravel(), routes[:, 1:].ravel()
    ok = (match[a] >= 0) & (match[b] >= 0)
    return a[ok], b[ok], np.stack([match[a[ok]], match[b[ok]]])


def reachability(inputs: TrialInputs, areas_m: Sequence[float] = (0.0, 3.0, 6.0), reach_m: float = 70.0
                 ) -> dict[str, Any]:
    """Share of consecutive matched pairs the second of which is unreachable from the first, per junction area."""
    g = inputs.dense.graph
    _, _, (sa, sb) = _route_pairs(inputs)
    turn = np.abs((g.heading[sb] - g.heading[sa] + 180.0) % 360.0 - 180.0) > 45.0
    out: dict[str, Any] = {"pairs": int(len(sa)), "turning_pairs": int(turn.sum()), "within_m": reach_m, "by_area": {}}
    for area in areas_m:
        chain = OdometryMotion(reach_m, junction_area_m=area).chain(g)
        ok = np.zeros(len(sa), dtype=bool)
        for i, (s, t) in enumerate(zip(sa, sb)):
            ok[i] = bool(np.any(chain.indices[chain.indptr[s]:chain.indptr[s + 1]] == t))
        out["by_area"][f"{area:g}"] = {"unreachable": int((~ok).sum()),
                                      "unreachable_turning": int((~ok & turn).sum()),
                                      "unreachable_share": round(float((~ok).mean()), 4)}
    return out


def lateral_offsets(inputs: TrialInputs) -> dict[str, Any]:
    """Signed across-road offset (+ right) of the routes' panoramas from their matched states."""
    g, area = inputs.dense.graph, inputs.area
    assert g.latlon is not None and area.latlon is not None
    match = matched_states(area, inputs.dense)
    ids = np.unique(area.test_routes[inputs.routes.route_ids])
    ids = ids[match[ids] >= 0]
    s = match[ids]
    lat0 = float(np.mean(g.latlon[:, 0]))
    scale = degree_scale(lat0)
    d = area.latlon[ids] * scale - g.latlon[s] * scale
    h = np.radians(g.heading[s])
    across = d[:, 1] * np.cos(h) - d[:, 0] * np.sin(h)
    # a two-way road: a state within 0.6 m heading the other way
    near = cKDTree(g.latlon * scale).query_ball_point(g.latlon[s] * scale, 0.6)
    two_way = np.array([any(abs((g.heading[j] - g.heading[i] + 180) % 360 - 180) > 150 for j in pl)
                        for i, pl in zip(s, near)])
    out: dict[str, Any] = {"panoramas": int(len(ids))}
    for name, sel in (("one_way", ~two_way), ("two_way", two_way)):
        a = across[sel]
        out[name] = {"n": int(sel.sum()), "median_signed_m": round(float(np.median(a)), 2) if len(a) else None,
                     "median_abs_m": round(float(np.median(np.abs(a))), 2) if len(a) else None,
                     "q90_abs_m": round(float(np.quantile(np.abs(a), 0.9)), 2) if len(a) else None,
                     "share_abs_over_5m": round(float((np.abs(a) > 5.0).mean()), 4) if len(a) else None}
    return out


def heading_change_tails(inputs: TrialInputs) -> dict[str, Any]:
    """Quantiles of |panorama heading change - map heading change| between consecutive matched panoramas."""
    g = inputs.dense.graph
    a, b, (sa, sb) = _route_pairs(inputs)
    yaw = inputs.area.graph.heading
    dy = (yaw[b] - yaw[a] + 180.0) % 360.0 - 180.0
    dm = (g.heading[sb] - g.heading[sa] + 180.0) % 360.0 - 180.0
    d = np.abs((dy - dm + 180.0) % 360.0 - 180.0)
    return {"pairs": int(len(d)), "quantiles_deg": {f"q{int(q * 100)}": round(float(np.quantile(d, q)), 1)
                                                    for q in (0.5, 0.9, 0.95, 0.99)},
            "share_over_30deg": round(float((d > 30.0).mean()), 4)}


def cnn_errors(inputs: TrialInputs) -> dict[str, Any]:
    """Per-bit error rate of the CNN bits against our map, and after an error at the previous panorama."""
    g = inputs.dense.graph
    a, b, (sa, sb) = _route_pairs(inputs)
    obs = inputs.area.observations(inputs.setup.observations).query
    ea, eb = obs[a] != g.bsd[sa], obs[b] != g.bsd[sb]
    return {"error_rate": np.round(eb.mean(axis=0), 4).tolist(),
            "error_rate_after_an_error": np.round((ea & eb).sum(axis=0) / np.maximum(ea.sum(axis=0), 1), 4).tolist(),
            "error_rate_after_no_error": np.round((~ea & eb).sum(axis=0) / np.maximum((~ea).sum(axis=0), 1),
                                                  4).tolist()}


def independent_flip_control(inputs: TrialInputs, rates: Sequence[float], seed: int = 1) -> dict[str, Any]:
    """The chosen design on our map's bits flipped independently at ``rates`` (per bit), beside the CNN bits."""
    oracle = prepare(dataclasses.replace(inputs.setup, oracle_bits=True), inputs.area.folder, inputs.osm,
                     None, inputs.dense.cache_file.parent if inputs.dense.cache_file else None, progress=False)
    oracle.calibration = inputs.calibration
    rng = np.random.default_rng(seed)
    p = np.asarray(rates, dtype=np.float64)
    flipped = []
    for s in oracle.routes.sequences:
        bits = s.observations[0]
        noisy = np.where(rng.random(bits.shape) < p, 1 - bits, bits).astype(np.uint8)
        flipped.append(TrialSequence(s.truth_latlon, [noisy, *s.observations[1:]], s.between, s.travelled_m, s.name,
                                     s.truth_heading_deg))
    oracle.routes = dataclasses.replace(oracle.routes, sequences=flipped)
    cnn = headline(run_trial(inputs, CHOSEN, smooth=False, progress=False).payload)
    control = headline(run_trial(oracle, CHOSEN, smooth=False, progress=False).payload)
    return {"flip_rates": np.round(p, 4).tolist(), "cnn_bits": cnn, "independent_flips": control}


@script("python -m evaluation.studies.trial_limits")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m evaluation.studies.trial_limits", description=__doc__.split("\n")[0])
    p.add_argument("--dataset", type=existing_dir, required=True)
    p.add_argument("--osm", type=existing_file, required=True)
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"))
    p.add_argument("--cache-dir", type=cache_dir, default=None)
    p.add_argument("--json", type=output_file, required=True)
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        inputs = prepare(TrialSetup(), args.dataset, args.osm, tuple(args.calibrate_on),
                         args.cache_dir or plan.cache(default_cache_dir(), "--cache-dir"), progress=False)
        errors = cnn_errors(inputs)
        out = {"area": inputs.area.name, "osm": args.osm, "reachability": reachability(inputs),
               "lateral_offsets": lateral_offsets(inputs), "heading_change_tails": heading_change_tails(inputs),
               "cnn_errors": errors, "control": independent_flip_control(inputs, errors["error_rate"])}
        write_json(args.json, out)
    import json

    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
