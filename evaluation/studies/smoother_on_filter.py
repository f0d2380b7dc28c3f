"""Study: the fixed-lag smoother fed by a real filter's output, on the project's synthetic dense city.

:mod:`evaluation.studies.smoother_lag` measures the smoother on simulated
modes with independent errors. Here the modes come from the dense histogram
filter itself (the virtual users of ``mapfilter experiment dense``: bits at
``--accuracy``, lr turns, 10 % odometry, simulated through the models): the best mode's mean
position and the heading of its head state, every step counted as dominant
(the filter's run does not expose its mode probability yet), the measured
odometry. Scored with :func:`evaluation.dense.scores.score_estimates`: the filter's
estimate, the smoothed estimate as it arrives (causal, comparable step for
step) and each step's last refinement (delayed by up to ``lag`` observations).

With ``--dataset`` and ``--osm`` the filter runs instead on a StreetLearn
area's published test routes localised on the dense OSM map, as ``mapfilter
trial`` does (CNN bits, lr turns, q for every bit, 10 % odometry); the truth
heading is then the panoramas' own heading.

Run::

    python -m evaluation.studies.smoother_on_filter --json smoother_on_filter.json
    python -m evaluation.studies.smoother_on_filter --json ws.json --routes 100 \
        --dataset ../shared/data/streetlearn/wallstreet5k \
        --osm ../shared/data/osm/manhattan_lower_financial_district.osm.pbf
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, existing_file, float_in, output_file, positive_int, seed
from evaluation.dense.scores import score_estimates
from evaluation.dense.sequence import TrialSequence
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from mapfilter.smoothing import FixedLagSmoother, LocalFrame, StepInput
from maps.atomic import write_json
from maps.definition import MapDefinition

LAGS = (1, 5, 10, 20)


def _filtered(graph: Any, seqs: list[TrialSequence], bits_model: Any, max_distance_m: float) -> list[Any]:
    """The histogram filter of ``mapfilter trial`` (odometry, lr turns, jump) over the sequences."""
    from evaluation.dense.run import localise_sequence
    from mapfilter import HistogramFilter, OdometryMotion
    from observation_models.odometry import OdometryModel
    from observation_models.turns import TurnModel

    filt = HistogramFilter(graph, bits_model, [OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)],
                           OdometryMotion(max_distance_m=max_distance_m, jump_probability=1e-3))
    return [localise_sequence(filt, s) for s in seqs]


def filter_runs(accuracy: float, n_routes: int, seed: int) -> tuple[Any, list[TrialSequence], list[Any]]:
    """The synthetic dense city, its virtual users and the histogram filter's runs on them."""
    from evaluation.experiments.dense import _sequences
    from maps.synthetic import synthetic_city
    from observation_models.bsd import BSDModel

    graph = synthetic_city(seed=2, spacing=2.0)
    cfg = {"alpha": accuracy, "turns": "lr", "turn_threshold": 60.0, "routes": n_routes, "length": 40,
           "step": (8.0, 16.0), "odometry_noise": 0.1, "seed": seed, "sensors": [], "between_sensors": []}
    seqs = _sequences(graph, cfg)
    return graph, seqs, _filtered(graph, seqs, BSDModel(accuracy), 30.0)


def trial_runs(dataset: str, osm: str, q: float, n_routes: int, seed: int) -> tuple[Any, list[TrialSequence],
                                                                                  list[Any]]:
    """A StreetLearn area's test routes on its dense OSM map, filtered as ``mapfilter trial`` does."""
    from evaluation.dense.inputs import default_cache_dir, dense_map, streetlearn_sequences
    from maps.errors import DataError
    from maps.streetlearn import StreetLearnArea
    from observation_models.bsd import ConfusionBSDModel
    from observation_models.odometry import OdometryModel
    from observation_models.turns import TurnModel

    area = StreetLearnArea(dataset)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the study needs coords.csv")
    dense = dense_map(area.latlon, osm, MapDefinition(spacing_m=2.0), default_cache_dir(), progress=False)
    routes = streetlearn_sequences(area, "bsd:resnet18", dense, [], [OdometryModel(0.1, 0.0), TurnModel("lr", 0.0, 60.0)],
                                   np.random.default_rng(seed), n_routes)
    seqs = routes.sequences
    longest = max(float(s.between[0].max(initial=0.0)) for s in seqs)
    return dense.graph, seqs, _filtered(dense.graph, seqs, ConfusionBSDModel(np.full(4, q), np.full(4, q)),
                                        longest * 1.3 + 6.0)


def smooth_runs(graph: Any, seqs: list[TrialSequence], runs: list[Any], lag: int
                ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(causal, delayed) smoothed lat/lon tracks of every run."""
    frame = LocalFrame(tuple(np.mean(graph.latlon, axis=0)))
    causal, delayed = [], []
    for run, seq in zip(runs, seqs):
        sm = FixedLagSmoother(lag=lag, origin_latlon=frame.origin_latlon)
        xy = frame.to_xy(run.estimate_latlon)
        now: list[np.ndarray] = []
        late: list[np.ndarray] = []
        for k in range(len(xy)):
            res = sm.add(StepInput(xy=xy[k], road_heading_deg=float(graph.heading[run.estimate_state[k]]),
                                   odometry_m=None if k == 0 else float(seq.between[0][k - 1])))
            now.append(res.latlon)
            late.append(res.latlon)
            for j, p in zip(res.window_steps, res.window_latlon):
                late[int(j)] = p
        causal.append(np.array(now))
        delayed.append(np.array(late))
    return causal, delayed


def _digest(summary: dict[str, Any]) -> dict[str, Any]:
    w5 = np.asarray(summary["within_5m"])
    along = np.array([np.nan if v is None else v for v in summary["median_along_road_near_m"]])
    return {"within_5m_mean_L10_40": round(float(w5[9:].mean()), 4), "within_5m_L20": summary["within_5m"][19],
            "within_5m_L40": summary["within_5m"][39],
            "median_along_road_near_m_mean_L10_40": round(float(np.mean(along[9:][np.isfinite(along[9:])])), 3),
            "at_route_length": summary["at_route_length"]}


@script("python -m evaluation.studies.smoother_on_filter")
def main(argv: list[str] | None = None) -> int:
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--accuracy", type=float_in(0.5, 1.0, lo_open=True, hi_open=True), nargs="+",
                   default=[0.85, 0.75], help="simulated bit accuracy (synthetic) or the model's q (--dataset)")
    p.add_argument("--routes", type=positive_int, default=40)
    p.add_argument("--seed", type=seed, default=1)
    p.add_argument("--dataset", type=existing_dir, help="StreetLearn area folder: run on its test routes instead")
    p.add_argument("--osm", type=existing_file, help="OpenStreetMap extract of --dataset")
    p.add_argument("--json", type=output_file, required=True)
    args = p.parse_args(argv)
    if (args.dataset is None) != (args.osm is None):
        p.error("--dataset and --osm go together")
    with OutputPlan() as plan:
        plan.declare_args(args)
        if args.dataset:  # its dense map is built there, or read back
            from evaluation.dense.inputs import default_cache_dir

            plan.cache(default_cache_dir(), "the dense-map cache")
        t0 = time.perf_counter()
        out: dict[str, Any] = {"routes": args.routes, "seed": args.seed, "lags": list(LAGS),
                               "data": args.dataset or "synthetic city (seed 2, 2 m)", "cases": []}
        for acc in args.accuracy:
            if args.dataset:
                graph, seqs, runs = trial_runs(args.dataset, args.osm, acc, args.routes, args.seed)
            else:
                graph, seqs, runs = filter_runs(acc, args.routes, args.seed)
            filtered = _digest(score_estimates([r.estimate_latlon for r in runs], seqs).summary)
            case: dict[str, Any] = {"accuracy": acc, "filtered": filtered, "causal": [], "delayed": []}
            print(f"accuracy {acc:g}: filter within 5 m, mean over L=10..40 "
                  f"{100 * filtered['within_5m_mean_L10_40']:.1f} %, L=40 {100 * filtered['within_5m_L40']:.1f} %, "
                  f"median |along| (≤ 25 m) {filtered['median_along_road_near_m_mean_L10_40']:.2f} m")
            for lag in LAGS:
                causal, delayed = smooth_runs(graph, seqs, runs, lag)
                c, d = (_digest(score_estimates(t, seqs).summary) for t in (causal, delayed))
                case["causal"].append(c)
                case["delayed"].append(d)
                print(f"  lag {lag:>2}: as it arrives {100 * c['within_5m_mean_L10_40']:.1f} % / L=40 "
                      f"{100 * c['within_5m_L40']:.1f} % / along {c['median_along_road_near_m_mean_L10_40']:.2f} m; "
                      f"last refinement {100 * d['within_5m_mean_L10_40']:.1f} % / along "
                      f"{d['median_along_road_near_m_mean_L10_40']:.2f} m")
            out["cases"].append(case)
        out["seconds"] = round(time.perf_counter() - t0, 1)
        write_json(args.json, out)
    print(f"  {out['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
