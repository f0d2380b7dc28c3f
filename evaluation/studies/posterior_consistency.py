"""Consistency of the filters' posterior where the models are exact: ECE on users drawn from the filter's own model.

Users are drawn from each filter's generative model
(:func:`evaluation.simulate.chain_users`: its prior, the motion's chain, the
same sensor models), so the probability a filter reports for its estimate is
calibrated by construction: the ECE (10 bins) over enough steps must be small
(``tests/test_posterior_consistency.py`` asserts <= 0.02); and for the exact
filters the whole posterior obeys the log-score identity (mean log
probability of the truth = minus the mean entropy, within 4 standard errors:
:func:`log_score_identity`). A normalisation or double-counting bug in a
filter shows here as a large ECE or a gap of many standard errors. Cases:

* ``histogram-exact`` / ``histogram-active``: the histogram filter, exact and on
  its active set (1e-30), BSD bits at 0.75, binary turns with error 0.1, uniform
  successors, on the project's synthetic city;
* ``particle``: the particle filter (20,000 particles) on the same users;
* ``dense-odometry``: a 2 m synthetic city, odometry motion within 24 m, the
  odometry control input, a heading-change sensor (20°) and BSD bits;
* ``double-counted``: the histogram filter fed the bits twice (the check failing
  as it must).

Run::

    python -m evaluation.studies.posterior_consistency --json results/posterior_consistency.json
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, output_file, text
from evaluation.calibration.reliability import posterior_calibration
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from evaluation.simulate import VirtualUsers, chain_users
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter, UniformSuccessors
from maps.atomic import write_json
from maps.location_graph import LocationGraph
from maps.synthetic import CityParams, synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.base import ObservationModel
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel

ECE_LIMIT = 0.02
#: routes whose whole posteriors are read for the log-score identity, and its tolerance in standard errors
IDENTITY_ROUTES, IDENTITY_SE = 300, 4.0


@functools.lru_cache(maxsize=None)
def city() -> LocationGraph:
    return synthetic_city(seed=3)


@functools.lru_cache(maxsize=None)
def dense_city() -> LocationGraph:
    return synthetic_city(seed=1, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0)


class CappedOdometry(OdometryModel):
    """Odometry whose measured distance never exceeds the motion's longest move (a control input may be anything:
    the filter conditions on it; beyond the longest move its fast path refuses it).

    Its cut-off is 8σ, not 4σ: the filter codes move lengths in 1/64 m, so a
    true move drawn within that of the cut-off could weigh 0 in the filter and
    end the true track; at 8σ such a move is never drawn (weight e^-32).
    """

    def __init__(self, sigma_rel: float, sigma_min_m: float, cap_m: float) -> None:
        super().__init__(sigma_rel, sigma_min_m, cutoff_sigmas=8.0)
        self.cap_m = cap_m

    def simulate(self, moves: Any, rng: np.random.Generator) -> np.ndarray:
        return np.minimum(super().simulate(moves, rng), self.cap_m)


class Twice(ObservationModel):
    """A model's log-likelihood counted twice (the double-counting bug the check must catch)."""

    consumes = "what the model consumes"

    def __init__(self, model: ObservationModel) -> None:
        self.model = model

    def log_likelihood(self, observation: Any, graph: LocationGraph) -> np.ndarray:
        return 2.0 * self.model.log_likelihood(observation, graph)

    def log_likelihood_many(self, observations: Any, graph: LocationGraph) -> np.ndarray:
        return 2.0 * self.model.log_likelihood_many(observations, graph)

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> Any:
        return self.model.simulate(state, graph, rng)


def _batches(users: VirtualUsers) -> tuple[Any, Any]:
    between = users.between[0] if len(users.between) == 1 else users.between
    return (users.observations[0] if len(users.observations) == 1 else users.observations), between


def calibration_of(filt: Any, users: VirtualUsers, identity_routes: int = 0) -> dict[str, Any]:
    """The posterior calibration of ``filt``'s estimates on ``users``; with ``identity_routes``, also the
    log-score identity on the first that many routes (:func:`log_score_identity`)."""
    obs, between = _batches(users)
    res = filt.run_batch(obs, between)
    out = posterior_calibration(res.max_probability, res.estimates == users.routes)
    if identity_routes:
        out["log_score_identity"] = log_score_identity(filt, users, identity_routes)
    return out


def log_score_identity(filt: Any, users: VirtualUsers, n_routes: int) -> dict[str, float]:
    """The whole posterior, not only its mode: ``E[log p(truth)] = -E[entropy]`` where the posterior is exact.

    Where ``p`` is the true posterior, the expected log probability it gives
    the truth is the expectation of ``Σ_s p_s log p_s``: the gap between the
    mean log score and minus the mean entropy is zero up to sampling noise
    (``se``: the standard error over routes). A filter whose posterior is wrong
    anywhere (a move not normalised, evidence counted twice) shows a gap of
    many standard errors, even where the mode's reliability stays fair.
    """
    from mapfilter import StateProbability
    from mapfilter.collect import Entropy

    part = VirtualUsers(users.routes[:n_routes], [np.asarray(o)[:n_routes] for o in users.observations],
                        [np.asarray(b)[:n_routes] for b in users.between])
    obs, between = _batches(part)
    res = filt.run_batch(obs, between, collect=[StateProbability(part.routes), Entropy()])
    per_route = (np.log(np.maximum(res.state_probability, 1e-300)) + res.entropy).mean(axis=1)
    return {"mean_log_p_truth": float(np.log(np.maximum(res.state_probability, 1e-300)).mean()),
            "mean_entropy": float(res.entropy.mean()), "gap": float(per_route.mean()),
            "se": float(per_route.std(ddof=1) / np.sqrt(len(per_route))), "routes": int(n_routes)}


def sparse_case(kind: str, n_routes: int = 1000, length: int = 25, seed: int = 0) -> dict[str, Any]:
    """A sparse-map case: ``histogram-exact``, ``histogram-active``, ``particle`` or ``double-counted``."""
    g, motion = city(), UniformSuccessors()
    obs, trans = [BSDModel(0.75)], [TurnModel("binary", 0.1, 30.0)]
    users = chain_users(g, motion, obs, trans, n_routes, length, np.random.default_rng(seed))
    filters = {"histogram-exact": lambda: HistogramFilter(g, obs, trans, motion, active_threshold=0.0),
               "histogram-active": lambda: HistogramFilter(g, obs, trans, motion, active_threshold=1e-30),
               "particle": lambda: ParticleFilter(g, obs, 20000, trans, motion, seed=2),
               "double-counted": lambda: HistogramFilter(g, [Twice(obs[0])], trans, motion)}
    # the identity needs whole posteriors (step by step): exact ones, so not the particles'
    return calibration_of(filters[kind](), users, 0 if kind == "particle" else IDENTITY_ROUTES)


def dense_case(n_routes: int = 800, length: int = 20, seed: int = 3) -> dict[str, Any]:
    """The dense-map case: odometry motion, the odometry control input, heading change and bits."""
    g, motion = dense_city(), OdometryMotion(max_distance_m=24.0)
    obs = [BSDModel(0.75)]
    trans = [CappedOdometry(sigma_rel=0.1, sigma_min_m=1.5, cap_m=23.0), HeadingChangeModel(20.0)]
    users = chain_users(g, motion, obs, trans, n_routes, length, np.random.default_rng(seed))
    return calibration_of(HistogramFilter(g, obs, trans, motion), users, IDENTITY_ROUTES)


CASES = {"histogram-exact": lambda: sparse_case("histogram-exact"),
         "histogram-active": lambda: sparse_case("histogram-active"),
         "particle": lambda: sparse_case("particle", n_routes=600, seed=1),
         "dense-odometry": dense_case,
         "double-counted": lambda: sparse_case("double-counted", n_routes=400)}


@script("python -m evaluation.studies.posterior_consistency")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(description=__doc__.split("\n")[0])
    p.add_argument("--cases", type=text, default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    p.add_argument("--json", type=output_file, default=None)
    args = p.parse_args(argv)
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        from maps.errors import DataError

        raise DataError(f"--cases: unknown {unknown}; expected some of {', '.join(CASES)}")
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = {}
        for name in names:
            cal = CASES[name]()
            out[name] = cal
            hi = cal["at_0.99"]
            ident = cal.get("log_score_identity")
            extra = "" if ident is None else f"  log-score gap {ident['gap']:+.3f} ± {ident['se']:.3f}"
            print(f"{name:18s} ECE {cal['ece']:.4f}  Brier {cal['brier']:.4f}  accuracy {cal['accuracy']:.3f}  "
                  f"n {cal['n']}  right at p >= 0.99: {hi['accuracy']} of {hi['count']}{extra}", flush=True)
        if args.json:
            write_json(args.json, {"how": "python -m evaluation.studies.posterior_consistency", "ece_limit": ECE_LIMIT,
                                   "cases": out})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
