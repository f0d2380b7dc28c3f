"""Motion models: how the walker may move between two observations, as a (possibly lifted) Markov chain.

A filter runs on *filter states*; each maps to one graph state (``loc``).
Every transition of the chain is a :class:`~observation_models.base.Moves`
entry (start and end graph state, path length), which the transition models
(turns, heading change, odometry) score.

* :class:`UniformSuccessors` — filter states are the graph states; the walker
  moves to each successor with equal probability (the default).
* :class:`NoUTurn` — a second-order chain: a filter state is the edge just
  travelled (plus one "just started" state per location), so the walker never
  steps straight back onto the state it came from.
  This is the part of the published search's no-revisit rule a filter can keep
  exactly, with memory linear in states + edges. Where the only way on is
  back, the walk ends there (as a route search candidate does).
* :class:`mapfilter.odometry.OdometryMotion` — on a dense map: any state
  reachable within a distance along the roads (the odometry model then says
  how far).

Every motion model may add a *jump*: with probability ``jump_probability``
per step the walker is anywhere the prior allows (a road missing from the
map, a one-way street walked the wrong way, a position off the mapped
roads), so a filter locked onto a wrong track recovers.

Subclass :class:`MotionModel` and override :meth:`MotionModel.edge_weights`
for other successor preferences (e.g. favouring straight on), or
:meth:`MotionModel.build_chain` for another chain.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import Moves

if TYPE_CHECKING:
    from mapfilter.along_road import RoadMoves


@dataclass(frozen=True, eq=False)
class Chain:
    """A Markov chain over filter states, in CSR form.

    Attributes
    ----------
    loc
        (S,) graph state each filter state stands for.
    start
        (S,) bool, filter states that can hold the initial belief.
    indptr, indices
        Transitions: filter state ``k`` moves to ``indices[indptr[k]:indptr[k+1]]``.
    weight
        (T,) prior transition probabilities (each row sums to 1, or 0 at dead ends).
    moves
        (T,) the move each transition makes on the graph.
    """

    loc: np.ndarray
    start: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    weight: np.ndarray
    moves: Moves

    @property
    def n_states(self) -> int:
        return int(self.loc.shape[0])

    @property
    def n_transitions(self) -> int:
        return int(self.indices.shape[0])

    def lift_prior(self, prior: np.ndarray) -> np.ndarray:
        """(S,) initial belief from an (N,) prior over graph states (on the start states only)."""
        return np.where(self.start, prior[self.loc], 0.0)

    @property
    def in_location_order(self) -> bool:
        """Whether the filter states are numbered in order of their graph state (:meth:`by_location`)."""
        return bool(np.all(self.loc[1:] >= self.loc[:-1]))

    def by_location(self) -> Chain:
        """The same chain with its filter states numbered in order of their graph state (ties in their own order).

        A dense step gathers each state's mass from its predecessors and the
        likelihood of its graph state. Numbered as :meth:`MotionModel.build_chain`
        builds them (for :class:`NoUTurn`, the N "just started" states, then one
        per edge), those reads scatter over the whole belief; numbered by
        location, the states of one place, and so most predecessors of a
        state, lie together (the no-U-turn pull on a 997,373-state city took
        4.1 ms instead of 6.5 ms, measured), and the states of a graph state
        are one contiguous slice. Each row keeps its order, and the states of
        one location theirs, so a location's marginal, and a state's pull from
        predecessors that lie at one place (every no-U-turn state's), add the
        same terms in the same order; sums over the whole belief add them in
        the new order (the last bits of a normaliser). Returns ``self`` when
        already in that order.
        """
        if self.in_location_order:
            return self
        loc = self.loc
        order = np.argsort(loc, kind="stable")
        new_id = np.empty_like(order)
        new_id[order] = np.arange(order.shape[0], dtype=order.dtype)
        counts = np.diff(self.indptr)[order]
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        take = np.repeat(self.indptr[:-1][order] - indptr[:-1], counts) + np.arange(indptr[-1], dtype=np.int64)
        return Chain(loc=loc[order], start=self.start[order], indptr=indptr,
                     indices=new_id[self.indices[take]].astype(self.indices.dtype), weight=self.weight[take],
                     moves=self.moves.take(take))


def edge_moves(graph: LocationGraph) -> Moves:
    """The edges of ``graph`` as moves (length: the straight distance between the states)."""
    src = graph.edge_sources()
    dst = graph.succ_indices
    length = np.linalg.norm(graph.xy[dst] - graph.xy[src], axis=1) if graph.n_edges else np.zeros(0)
    return Moves(graph, src.astype(np.int64), dst.astype(np.int64), length)


class MotionModel:
    """Base motion model: first-order, successors weighted by :meth:`edge_weights`.

    Parameters
    ----------
    jump_probability
        Probability per step of a move the map cannot explain (mass spread over the prior), in [0, 1).
    """

    def __init__(self, jump_probability: float = 0.0) -> None:
        if not (np.isfinite(jump_probability) and 0.0 <= jump_probability < 1.0):
            raise DataError(f"jump_probability: expected a probability in [0, 1), got {jump_probability}")
        self.jump_probability = float(jump_probability)
        self._chains: tuple[LocationGraph, Chain] | None = None

    def edge_weights(self, graph: LocationGraph) -> np.ndarray:
        """(E,) unnormalised preference of each edge; default uniform."""
        return np.ones(graph.n_edges)

    def chain(self, graph: LocationGraph) -> Chain:
        """The chain over filter states for ``graph`` (built once per graph: graphs are immutable), its states
        numbered by location (:meth:`Chain.by_location`)."""
        if self._chains is None or self._chains[0] is not graph:
            self._chains = (graph, self.build_chain(graph).by_location())
        return self._chains[1]

    def build_chain(self, graph: LocationGraph) -> Chain:
        n = graph.n_states
        w = self.edge_weights(graph).astype(np.float64)
        src = graph.edge_sources()
        tot = np.bincount(src, weights=w, minlength=n)
        return Chain(loc=np.arange(n, dtype=np.int64), start=np.ones(n, dtype=bool),
                     indptr=graph.succ_indptr.astype(np.int64), indices=graph.succ_indices.astype(np.int64),
                     weight=w / np.where(tot[src] > 0, tot[src], 1.0), moves=edge_moves(graph))

    def size_estimate(self, graph: LocationGraph) -> tuple[int, int]:
        """(filter states, transitions) the chain of ``graph`` will have, without building it (for memory checks).

        The default is the first-order chain's: the graph's states and edges.
        """
        return graph.n_states, graph.n_edges

    def road_moves(self, graph: LocationGraph) -> RoadMoves | None:
        """The chain's moves grouped along the roads (:mod:`mapfilter.along_road`), or None (the default): the
        histogram filter then steps the pairwise :meth:`chain`. A motion that returns them moves the filter
        states of the graph itself (a first-order chain)."""
        return None

    def road_size_estimate(self, graph: LocationGraph) -> tuple[int, int] | None:
        """(states, crossing moves) of :meth:`road_moves` without building them (memory checks), or None."""
        return None

    def road_key(self) -> Hashable | None:
        """A key of :meth:`road_moves`: two motions with equal keys give the same moves on every graph, so the
        filters built with them on one graph share their along-road tables. None (the default): never shared."""
        return None

    def __repr__(self) -> str:
        jump = f"jump_probability={self.jump_probability:g}" if self.jump_probability else ""
        return f"{type(self).__name__}({jump})"


class UniformSuccessors(MotionModel):
    """Each successor equally likely (the default motion model).

    Examples
    --------
    >>> from maps.location_graph import LocationGraph, csr_from_lists
    >>> import numpy as np
    >>> ip, ix = csr_from_lists([[1, 2], [0], [0]])
    >>> g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, np.zeros((3, 4)))
    >>> UniformSuccessors().chain(g).weight.tolist()
    [0.5, 0.5, 1.0, 1.0]
    """


class NoUTurn(MotionModel):
    """Second-order motion: never step straight back to the previous state.

    Filter states, as :meth:`build_chain` makes them: ``0..N-1`` "just started
    at location s", then ``N + e`` "arrived via edge e" (:meth:`chain` numbers
    them by location). Successors of an arrival exclude the edge's source.
    """

    def build_chain(self, graph: LocationGraph) -> Chain:
        n, e_count = graph.n_states, graph.n_edges
        ip, ix = graph.succ_indptr.astype(np.int64), graph.succ_indices.astype(np.int64)
        src = graph.edge_sources().astype(np.int64)
        pref = self.edge_weights(graph).astype(np.float64)
        out_deg = np.diff(ip)
        # rows: start state s → every out-edge of s; arrival via e → the out-edges of dst[e] (in successor order)
        # except those back to src[e]. Each row is a run of consecutive edge ids, so all rows are one gather.
        row_lo = np.concatenate([ip[:-1], ip[ix]])
        row_len = np.concatenate([out_deg, out_deg[ix]])
        owner = np.repeat(np.arange(n + e_count, dtype=np.int64), row_len)
        run_start = np.repeat(np.cumsum(row_len) - row_len, row_len)
        edge = row_lo[owner] + (np.arange(owner.size, dtype=np.int64) - run_start)
        back = np.zeros(owner.size, dtype=bool)
        arrival = owner >= n
        back[arrival] = ix[edge[arrival]] == src[owner[arrival] - n]
        edge, owner = edge[~back], owner[~back]
        counts = np.bincount(owner, minlength=n + e_count).astype(np.int64)
        tot = np.bincount(owner, weights=pref[edge], minlength=n + e_count)
        weight = pref[edge] / np.where(tot[owner] > 0, tot[owner], 1.0)
        return Chain(loc=np.concatenate([np.arange(n), ix]).astype(np.int64),
                     start=np.concatenate([np.ones(n, bool), np.zeros(e_count, bool)]),
                     indptr=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), indices=n + edge,
                     weight=weight, moves=edge_moves(graph).take(edge))

    def size_estimate(self, graph: LocationGraph) -> tuple[int, int]:
        """Filter states N + E and at most Σ_e outdeg(dst e) transitions (the U-turns are fewer)."""
        out_deg = np.diff(graph.succ_indptr)
        return graph.n_states + graph.n_edges, int(out_deg.sum() + out_deg[graph.succ_indices].sum())


def motion_by_name(name: str, jump_probability: float = 0.0) -> MotionModel:
    """``"uniform"`` or ``"no-uturn"``."""
    table = {"uniform": UniformSuccessors, "no-uturn": NoUTurn}
    if name not in table:
        raise DataError(f"motion model: expected one of {sorted(table)}, got {name!r}")
    return table[name](jump_probability=jump_probability)
