"""Virtual users: random routes on a location graph and simulated BSD observations."""

from __future__ import annotations

import os

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph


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


def corrupt_bits(bits: np.ndarray, accuracy: float | np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Flip each bit with probability ``1 - accuracy`` (scalar, or one per bit column)."""
    acc = np.broadcast_to(np.asarray(accuracy, dtype=np.float64), bits.shape[-1:])
    if np.any((acc < 0.5) | (acc > 1.0)):
        raise DataError(f"accuracy: expected values in [0.5, 1], got {acc.tolist()}")
    flip = rng.random(bits.shape) >= acc
    return np.where(flip, 1 - bits, bits).astype(np.uint8)


def corrupt_bits_confusion(bits: np.ndarray, tpr: float | np.ndarray, tnr: float | np.ndarray,
                           rng: np.random.Generator) -> np.ndarray:
    """Observed bits from a classifier with a given confusion, per bit column or shared.

    Parameters
    ----------
    bits
        (..., 4) true bits.
    tpr, tnr
        True-positive rate P(observed 1 | true 1) and true-negative rate
        P(observed 0 | true 0), each a scalar or one value per bit column, in [0.5, 1].
        ``tpr == tnr == α`` is :func:`corrupt_bits` at accuracy α.
    """
    tp = np.broadcast_to(np.asarray(tpr, dtype=np.float64), bits.shape[-1:])
    tn = np.broadcast_to(np.asarray(tnr, dtype=np.float64), bits.shape[-1:])
    if np.any((tp < 0.5) | (tp > 1.0) | (tn < 0.5) | (tn > 1.0)):
        raise DataError(f"confusion: expected TPR/TNR in [0.5, 1], got {tp.tolist()} / {tn.tolist()}")
    keep = np.where(bits == 1, tp, tn)
    flip = rng.random(bits.shape) >= keep
    return np.where(flip, 1 - bits, bits).astype(np.uint8)


def save_routes(target: str | os.PathLike[str], routes: np.ndarray, observed: np.ndarray, turns: np.ndarray,
                **meta: float | str) -> None:
    """Write the routes, observed bits and turns (and scalar metadata) to ``.npz`` atomically,
    so every method and any later re-run sees exactly the same virtual users."""
    from maps.atomic import atomic_path

    with atomic_path(target, suffix=".npz") as tmp:
        np.savez_compressed(tmp, routes=routes, observed=observed, turns=turns,
                            **{k: np.array(v) for k, v in meta.items()})


def load_routes(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a file written by :func:`save_routes`."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a routes file written by save_routes ({exc})") from exc


def dense_sequences(graph: LocationGraph, n_routes: int, n_obs: int, rng: np.random.Generator,
                    accuracy: float | np.ndarray = 0.75, step_m: tuple[float, float] = (8.0, 16.0),
                    odometry_noise: float = 0.1, turn_mode: str = "none", turn_threshold: float = 60.0) -> list:
    """Virtual users for dense trials: continuous positions along random walks, observed every 8–16 m.

    Each user walks a random route of the graph without revisits; observation
    points are drawn at random gaps of ``step_m`` metres along the polyline
    through the visited states (so they fall *between* map locations). At
    each point the user observes the BSD of the state just passed, corrupted
    at ``accuracy``; the turn between two points comes from the headings of
    the states passed; odometry is the distance travelled times
    ``1 + odometry_noise · N(0, 1)``.

    Returns
    -------
    list of :class:`evaluation.trial.TrialSequence`
    """
    from evaluation.trial import TrialSequence
    from maps.turns import classify_turns, heading_change

    if graph.latlon is None or not graph.positions_known:
        raise DataError(f"{graph.name}: dense virtual users need positions and lat/lon")
    if not (0 < step_m[0] <= step_m[1]):
        raise DataError(f"step_m: expected 0 < min <= max, got {step_m}")
    spacing = float(np.median(np.linalg.norm(graph.xy[graph.succ_indices] - graph.xy[graph.edge_sources()], axis=1)))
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
        latlon = ll[k] + frac[:, None] * (ll[k + 1] - ll[k])  # linear in degrees: exact enough over 2 m
        states = walk[k]
        turns = None
        if turn_mode != "none":
            turns = classify_turns(heading_change(graph.heading[states[:-1]], graph.heading[states[1:]]), turn_mode,
                                   turn_threshold).astype(np.int64)
        steps = np.diff(at)
        odo = np.maximum(steps * (1 + odometry_noise * rng.standard_normal(len(steps))), 0.0)
        out.append(TrialSequence(truth_latlon=latlon, bits=corrupt_bits(graph.bsd[states], accuracy, rng), turns=turns,
                                 odometry_m=odo, travelled_m=np.concatenate([[0.0], np.cumsum(steps)]),
                                 name=f"virtual-{r}"))
    return out
