"""The viewer page of a long run, whole and thinned (``--html-max-steps``): size and write time side by side.

A synthetic long run: ``--steps`` observations along the synthetic city's
states, each with a posterior of 300 points (the page's cap), the truth a few
metres off the estimate. The page is written whole and with each
``--max-steps``, in one run, into a temporary folder.

Usage::

    python -m evaluation.benchmarks.viewer_thinning [--steps 10000] [--max-steps 2000 500]
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from evaluation.arguments import CommandParser, positive_int
from evaluation.exits import script


@script("python -m evaluation.benchmarks.viewer_thinning")
def main(argv: Sequence[str] | None = None) -> int:
    """Write the pages and print their sizes."""
    from evaluation.dense.viewer import TrialView, write_trial_html
    from maps.basemap import Basemap
    from maps.synthetic import synthetic_city

    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=positive_int, default=10_000, help="observations in the run (default 10000)")
    p.add_argument("--max-steps", type=positive_int, nargs="+", default=[2000, 500], help="thinned page sizes")
    args = p.parse_args(argv)
    graph = synthetic_city(seed=0)
    assert graph.latlon is not None
    rng = np.random.default_rng(0)
    n, k = args.steps, 300
    states = rng.integers(0, graph.n_states, n)
    est = graph.latlon[states]
    post = [graph.latlon[rng.integers(0, graph.n_states, k)] for _ in range(n)]
    weight = [rng.dirichlet(np.ones(k)) for _ in range(n)]
    view = TrialView(estimate_latlon=est, posterior_latlon=post, posterior_weight=weight,
                     truth_latlon=est + rng.normal(0, 2e-5, est.shape), observed_bits=graph.bsd[states],
                     map_bits=graph.bsd[states], time_s=np.arange(n, dtype=float), title="long run")
    base = Basemap.from_graph(graph)
    print(f"a run of {n} observations, {k} posterior points each, on {graph.name} ({graph.n_states} states)")
    with tempfile.TemporaryDirectory() as tmp:
        for m in [None, *args.max_steps]:
            t0 = time.perf_counter()
            size = write_trial_html(Path(tmp) / f"page-{m}.html", view, base, max_steps=m)
            shown = n if m is None else min(n, m)
            print(f"  max_steps {m!s:>5s}: {shown:6d} observations shown, {size / 1e6:6.1f} MB, "
                  f"written in {time.perf_counter() - t0:5.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
