"""Virtual users, simulated *through the models*: random routes, each sensor's ``simulate``.

A virtual user walks a random route; every observation model simulates what
it observes at each true state (``ObservationModel.simulate_many``) and every
transition model what it measures along each true move between two
observations (``TransitionModel.simulate``). So a user's own sensor model is
evaluated exactly like the project's: the BSD bits of the thesis' virtual
users (each bit flipped with probability 1 - α) are ``BSDModel(α)``'s
simulation, the turn codes ``TurnModel``'s, odometry ``OdometryModel``'s.

The random numbers are drawn in a fixed order (routes, then each observation
model, then each transition model), so every condition of an experiment with
the same seed sees the same routes and the same BSD bits, whatever else is
simulated.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapfilter.motion import edge_moves
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import Moves


def random_routes(graph: LocationGraph, n_routes: int, length: int, rng: np.random.Generator,
                  max_tries: int = 200) -> np.ndarray:
    """(n_routes, length) random walks without revisits.

    Each walk starts at a uniformly drawn state and moves to a uniformly drawn
    successor not yet on the walk; walks that get stuck are redrawn.

    Raises
    ------
    DataError
        If no walk of the requested length can be found.
    """
    if n_routes < 1 or length < 1:
        raise DataError(f"routes: expected n_routes >= 1 and length >= 1, got {n_routes}, {length}")
    indptr, indices = graph.succ_indptr, graph.succ_indices
    out = np.empty((n_routes, length), dtype=np.int64)
    for r in range(n_routes):
        for _ in range(max_tries):
            route = [int(rng.integers(graph.n_states))]
            seen = {route[0]}
            while len(route) < length:
                s = route[-1]
                options = [t for t in indices[indptr[s]:indptr[s + 1]].tolist() if t not in seen]
                if not options:
                    break
                nxt = options[int(rng.integers(len(options)))]
                route.append(nxt)
                seen.add(nxt)
            if len(route) == length:
                out[r] = route
                break
        else:
            raise DataError(f"{graph.name}: found no route of {length} states without revisits in {max_tries} tries")
    return out


def route_moves(graph: LocationGraph, routes: np.ndarray) -> Moves:
    """The true moves along routes (R, L): each consecutive pair, (R·(L-1),) moves in route order."""
    routes = np.asarray(routes, dtype=np.int64)
    src, dst = routes[:, :-1].reshape(-1), routes[:, 1:].reshape(-1)
    length = np.linalg.norm(graph.xy[dst] - graph.xy[src], axis=1) if src.size else np.zeros(0)
    return Moves(graph, src, dst, length)


def _simulated(model: Any, method: str, *args: Any) -> Any:
    """``model.<method>(*args)``; whatever a (user's) model raises is one line naming it, not mapfilter's bug."""
    try:
        return getattr(model, method)(*args)
    except DataError as exc:
        raise DataError(f"{type(model).__name__}.{method}: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - a plug-in's simulate may raise anything
        raise DataError(f"{type(model).__name__}.{method} raised {type(exc).__name__}: {exc}") from exc


def simulate_observations(models: Sequence[Any], graph: LocationGraph, states: np.ndarray,
                          rng: np.random.Generator) -> list[Any]:
    """One batch (R, L, ...) per observation model: what each observes at the true states (R, L)."""
    return [_simulated(m, "simulate_many", states, graph, rng) for m in models]


def simulate_between(models: Sequence[Any], moves: Moves, shape: tuple[int, int], rng: np.random.Generator
                     ) -> list[np.ndarray]:
    """One batch (R, L-1, ...) per transition model: what each measures along the true moves (R·(L-1),)."""
    out = []
    for m in models:
        values = np.asarray(_simulated(m, "simulate", moves, rng))
        if values.shape[:1] != (len(moves),):
            raise DataError(f"{type(m).__name__}.simulate: expected one measurement per move ({len(moves)}), "
                            f"got shape {values.shape}")
        out.append(values.reshape(shape + values.shape[1:]))
    return out


@dataclass
class VirtualUsers:
    """Routes of virtual users and what their sensors gave.

    Attributes
    ----------
    routes
        (R, L) true states.
    observations
        One batch (R, L, ...) per observation model.
    between
        One batch (R, L-1, ...) per transition model.
    """

    routes: np.ndarray
    observations: list[Any]
    between: list[np.ndarray]


def virtual_users(graph: LocationGraph, n_routes: int, length: int, observation_models: Sequence[Any],
                  transition_models: Sequence[Any], rng: np.random.Generator) -> VirtualUsers:
    """Random routes on ``graph`` observed through the models."""
    routes = random_routes(graph, n_routes, length, rng)
    obs = simulate_observations(observation_models, graph, routes, rng)
    between = simulate_between(transition_models, route_moves(graph, routes), (n_routes, length - 1), rng)
    return VirtualUsers(routes, obs, between)


def save_routes(target: str | os.PathLike[str], routes: np.ndarray, observed: Sequence[Any],
                between: Sequence[np.ndarray], **meta: float | str) -> None:
    """Write the routes and every sensor's batch (and scalar metadata) to ``.npz`` atomically,
    so every method and any later re-run sees exactly the same virtual users."""
    from maps.atomic import atomic_path

    arrays: dict[str, Any] = {"routes": routes}
    arrays.update({f"observed_{k}": np.asarray(o) for k, o in enumerate(observed)})
    arrays.update({f"between_{k}": np.asarray(b) for k, b in enumerate(between)})
    with atomic_path(target, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays, **{k: np.array(v) for k, v in meta.items()})


def dense_walks(graph: LocationGraph, n_routes: int, n_obs: int, rng: np.random.Generator,
                step_m: tuple[float, float] = (8.0, 16.0)) -> list[dict[str, np.ndarray]]:
    """Walks for dense trials: continuous positions along random routes, an observation every 8–16 m.

    Each user walks a random route of the graph without revisits; observation
    points are drawn at random gaps of ``step_m`` metres along the polyline
    through the visited states (so they fall *between* map locations).

    Returns
    -------
    list of dict
        ``states`` (L,) the state just passed at each observation, ``latlon``
        (L, 2) the true position, ``steps_m`` (L-1,) the distance walked between
        consecutive observations.
    """
    if graph.latlon is None or not graph.positions_known:
        raise DataError(f"{graph.name}: dense virtual users need positions and lat/lon")
    if not (0 < step_m[0] <= step_m[1]):
        raise DataError(f"step_m: expected 0 < min <= max, got {step_m}")
    lengths = edge_moves(graph).length_m
    spacing = float(np.median(lengths)) if lengths.size else 1.0
    n_states = int(np.ceil(n_obs * step_m[1] / max(spacing, 1e-6))) + 2
    walks = random_routes(graph, n_routes, n_states, rng)
    out = []
    for r, walk in enumerate(walks):
        xy = graph.xy[walk]
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        at = np.cumsum(np.concatenate([[rng.uniform(0, spacing)], rng.uniform(*step_m, n_obs - 1)]))
        if at[-1] > cum[-1]:
            raise DataError(f"{graph.name}: walk {r} too short for {n_obs} observations")
        k = np.searchsorted(cum, at, side="right") - 1  # the state just passed
        frac = (at - cum[k]) / np.maximum(cum[k + 1] - cum[k], 1e-9)
        ll = graph.latlon[walk]
        out.append({"states": walk[k], "latlon": ll[k] + frac[:, None] * (ll[k + 1] - ll[k]),  # linear: exact over 2 m
                    "steps_m": np.diff(at)})
    return out


def chain_users(graph: LocationGraph, motion: Any, observation_models: Sequence[Any], transition_models: Sequence[Any],
                n_routes: int, length: int, rng: np.random.Generator, prior: np.ndarray | None = None) -> VirtualUsers:
    """Users drawn from a filter's own generative model: its prior, its motion's chain and its sensors.

    Where :func:`virtual_users` walks routes without revisits (the thesis'
    users), these walk the motion model's chain itself: the start from the
    prior lifted onto the chain's start states, each move drawn by the
    chain's transition weights, every measurement between observations drawn
    through its transition model along the move made, every observation
    through its observation model at the state reached. A *conditional*
    transition model (a control input, e.g. odometry) is the filter's
    ``p(move | state, measurement)``: the measurement is simulated along a
    transition drawn anywhere on the chain (so it says nothing of the state:
    a control input, not evidence), then the move made is drawn in
    proportion to the chain's weight times the model's likelihood of it.
    Filtering these users with the same models, the posterior is calibrated
    by construction (the consistency check of the filters); the motion must
    have no jump (a jump is not a generative move) and no dead end.

    Raises
    ------
    DataError
        A walk reaching a state the chain cannot leave, or a motion with a jump.
    """
    from mapfilter._setup import check_prior

    if float(getattr(motion, "jump_probability", 0.0)) > 0:
        raise DataError(f"chain_users: {motion!r} has a jump, which is not a move users can make")
    chain = motion.chain(graph)
    start = chain.lift_prior(check_prior(prior, graph.n_states))
    k = rng.choice(chain.n_states, size=n_routes, p=start / start.sum())
    states = np.empty((n_routes, length), dtype=np.int64)
    states[:, 0] = chain.loc[k]
    between = [np.empty((n_routes, max(length - 1, 0)), dtype=object) for _ in transition_models]
    conditional = [i for i, m in enumerate(transition_models) if m.conditional]
    for r in range(n_routes):
        for t in range(1, length):
            lo, hi = int(chain.indptr[k[r]]), int(chain.indptr[k[r] + 1])
            w = np.asarray(chain.weight[lo:hi], dtype=np.float64)
            if not w.sum() > 0:
                raise DataError(f"chain_users: {graph.name}: state {chain.loc[k[r]]} has no way on under {motion!r}")
            moves = chain.moves.take(np.arange(lo, hi))
            if conditional:
                proposal = chain.moves.take(np.array([rng.integers(chain.n_transitions)]))
                log_w = np.log(np.maximum(w, 1e-300))
                for i in conditional:
                    m = transition_models[i]
                    between[i][r, t - 1] = np.asarray(m.simulate(proposal, rng))[0]
                    log_w = log_w + np.asarray(m.log_likelihood(between[i][r, t - 1], moves), dtype=np.float64)
                if not np.isfinite(log_w.max()):
                    raise DataError(f"chain_users: no move of state {chain.loc[k[r]]} explains the control input")
                w = np.exp(log_w - log_w.max())
            j = int(rng.choice(hi - lo, p=w / w.sum()))
            for i, m in enumerate(transition_models):
                if not m.conditional:
                    between[i][r, t - 1] = np.asarray(m.simulate(moves.take(np.array([j])), rng))[0]
            k[r] = chain.indices[lo + j]
            states[r, t] = chain.loc[k[r]]
    obs = simulate_observations(observation_models, graph, states, rng)
    return VirtualUsers(states, obs, [np.asarray(b.tolist()) for b in between])
