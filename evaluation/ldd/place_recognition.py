"""Image-to-image place recognition: LDD against the seed's baselines (Table 3.1).

A dataset folder holds ``query/`` and ``ref/`` images (sorted by name: index
``i`` is the i-th file) and optionally a ground truth: ``ground_truth.csv``
(``query_index, ref_index_same_place, ref_indices_tolerant`` with a
space-separated list) or VPR-Bench's ``ground_truth_new.npy``; without one,
query ``i`` matches ref ``i``.

Metrics
-------
* precision at 100 % recall: every query is matched to its best reference;
  the fraction of those matches in the ground-truth set.
* precision–recall curve: a query's match is accepted when the ratio of its
  best to its second-best similarity is at least a threshold. Precision =
  correct accepted / accepted; recall = correct accepted / (correct accepted +
  rejected), so accepting every query gives recall 1 (every query has a true
  reference).
"""

from __future__ import annotations

import csv
import hashlib
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maps.atomic import atomic_open, atomic_path, save_figure, write_json
from maps.errors import DataError
from observation_models.images.baselines import CLM, CWI, GIST, CLMDescriptor, DenseSIFT, LDDMethod
from observation_models.images.ldd import LDD_25, LDD_50, LDDConfig
from observation_models.images.proposals import read_image
from observation_models.ldd_matching import LDDescriptor

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".tif", ".tiff")
DEFAULT_METHODS: tuple[str, ...] = ("LDD-25", "LDD-50", "CLM-25", "CLM-50", "CWI", "SIFT", "GIST")
ALL_METHODS: tuple[str, ...] = DEFAULT_METHODS + ("vLDD-25", "vLDD-50")


@dataclass
class PairDataset:
    """Query and reference image paths with the set of correct references per query."""

    name: str
    queries: list[Path]
    refs: list[Path]
    ground_truth: list[frozenset[int]]


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder, sorted by name."""
    if not folder.is_dir():
        raise DataError(f"{folder}: image folder not found")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DataError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def load_pair_dataset(root: str | os.PathLike[str]) -> PairDataset:
    """Read a query/ref dataset folder (see the module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder not found (expected query/ and ref/ inside)")
    queries, refs = list_images(root / "query"), list_images(root / "ref")
    gt: list[frozenset[int]]
    if (root / "ground_truth.csv").is_file():
        gt = [frozenset()] * len(queries)
        with open(root / "ground_truth.csv", newline="") as fh:
            for row in csv.DictReader(fh):
                try:
                    q = int(row["query_index"])
                    tol = row.get("ref_indices_tolerant") or row["ref_index_same_place"]
                    gt[q] = frozenset(int(v) for v in str(tol).split())
                except (KeyError, ValueError, IndexError) as exc:
                    raise DataError(f"{root / 'ground_truth.csv'}: bad row {row} ({exc})") from exc
    elif (root / "ground_truth_new.npy").is_file():
        raw = np.load(root / "ground_truth_new.npy", allow_pickle=True)  # VPR-Bench stores an object array
        gt = [frozenset()] * len(queries)
        for q, refs_ok in raw:
            gt[int(q)] = frozenset(int(v) for v in np.atleast_1d(refs_ok))
    else:
        if len(queries) != len(refs):
            raise DataError(f"{root}: no ground truth file and {len(queries)} queries vs {len(refs)} refs")
        gt = [frozenset([i]) for i in range(len(queries))]
    if any(not g for g in gt) or max(max(g) for g in gt) >= len(refs):
        raise DataError(f"{root}: ground truth leaves a query without a valid reference index")
    return PairDataset(root.name, queries, refs, gt)


# ----------------------------------------------------------------- methods
def build_methods(names: Sequence[str], backbone_name: str = "efficientnet-lite0", weights: str | None = None,
                  device: str | None = None, edge_model: str | None = None,
                  ldd_rule: str = "best-pair") -> dict[str, object]:
    """Instantiate the named methods, sharing one backbone and one proposer."""
    unknown = [n for n in names if n not in ALL_METHODS]
    if unknown:
        raise DataError(f"unknown method(s) {unknown}; expected some of {ALL_METHODS}")
    from observation_models.images.backbones import load_backbone
    from observation_models.images.proposals import EdgeBoxProposer

    needs_cnn = any(n != "SIFT" and n != "GIST" for n in names)
    backbone = load_backbone(backbone_name, weights, device) if needs_cnn else None
    proposer = EdgeBoxProposer(edge_model=edge_model)
    out: dict[str, object] = {}
    for n in names:
        if n.endswith("LDD-25") or n.endswith("LDD-50"):
            counts = LDD_25 if n.endswith("25") else LDD_50
            out[n] = LDDMethod(n, backbone, LDDConfig(counts=counts, vanishing_point=n.startswith("v")), proposer,
                               ldd_rule)
        elif n.startswith("CLM"):
            out[n] = CLM(backbone, int(n.split("-")[1]), proposer=proposer)
        elif n == "CWI":
            out[n] = CWI(backbone)
        elif n == "SIFT":
            out[n] = DenseSIFT()
        else:
            out[n] = GIST()
    return out


def _save_desc(desc: object, path: Path) -> None:
    if isinstance(desc, LDDescriptor):
        desc.save(path)
        return
    arrays = {"features": desc.features, "boxes": desc.boxes} if isinstance(desc, CLMDescriptor) else {"x": desc}
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def _load_desc(path: Path) -> object:
    with np.load(path, allow_pickle=False) as d:
        if "f0" in d.files:
            return LDDescriptor.load(path)
        if "features" in d.files:
            return CLMDescriptor(d["features"], d["boxes"])
        return d["x"]


def describe_all(method: object, paths: Sequence[Path], cache_dir: Path | None, label: str) -> list:
    """Descriptors of ``paths`` with ``method``, cached per image under ``cache_dir`` (atomic writes)."""
    out = []
    for path in tqdm(paths, desc=label, leave=False, disable=None):
        cached = None
        if cache_dir is not None:
            st = path.stat()
            tag = hashlib.sha1(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:12]
            cached = cache_dir / f"{path.stem}-{tag}.npz"
            if cached.is_file():
                out.append(_load_desc(cached))
                continue
        desc = method.describe(read_image(path), str(path))
        if cached is not None:
            _save_desc(desc, cached)
        out.append(desc)
    return out


# ----------------------------------------------------------------- metrics
def precision_at_full_recall(sim: np.ndarray, gt: Sequence[frozenset[int]]) -> float:
    """Fraction of queries whose best reference is correct."""
    best = sim.argmax(axis=1)
    return float(np.mean([b in g for b, g in zip(best, gt)]))


def pr_curve(sim: np.ndarray, gt: Sequence[frozenset[int]]) -> list[list[float]]:
    """``[[recall, precision], ...]`` from the best / second-best ratio threshold, by increasing recall."""
    order = np.sort(sim, axis=1)
    best, second = order[:, -1], order[:, -2] if sim.shape[1] > 1 else np.zeros(sim.shape[0])
    # ratio of best to second best; shift so both are positive (similarities may be negative)
    shift = max(0.0, -float(sim.min())) + 1e-9
    ratio = (best + shift) / (second + shift)
    correct = np.array([b in g for b, g in zip(sim.argmax(axis=1), gt)])
    n = len(correct)
    idx = np.argsort(-ratio, kind="stable")  # accept the most distinctive first
    tp = np.cumsum(correct[idx])
    accepted = np.arange(1, n + 1)
    rejected = n - accepted
    precision = tp / accepted
    recall = tp / np.maximum(tp + rejected, 1)
    return [[float(r), float(p)] for r, p in zip(recall, precision)]


# ------------------------------------------------------------- the experiment
def run_ldd_eval(dataset_dir: str | os.PathLike[str], methods: Sequence[str] = DEFAULT_METHODS,
                 cache_dir: str | os.PathLike[str] | None = None, backbone: str = "efficientnet-lite0",
                 weights: str | None = None, device: str | None = None, edge_model: str | None = None,
                 progress: Callable[[str], None] | None = None,
                 ldd_rule: str = "best-pair") -> tuple[dict, dict[str, np.ndarray]]:
    """Evaluate ``methods`` on a dataset folder.

    Returns
    -------
    report, similarity
        The JSON report (``dataset``, ``n_queries``, ``methods`` → precision at
        full recall and PR curve) and each method's (n_q, n_r) similarity matrix.
    """
    data = load_pair_dataset(dataset_dir)
    impl = build_methods(methods, backbone, weights, device, edge_model, ldd_rule)
    report: dict = {"dataset": data.name, "n_queries": len(data.queries), "n_refs": len(data.refs),
                    "backbone": backbone, "ldd_rule": ldd_rule, "methods": {}}
    sims: dict[str, np.ndarray] = {}
    for name, method in impl.items():
        if progress:
            progress(name)
        sub = None if cache_dir is None else Path(cache_dir) / f"{name}-{backbone}-{_weights_tag(weights, edge_model)}"
        q = describe_all(method, data.queries, sub, f"{name} queries")
        r = describe_all(method, data.refs, sub, f"{name} refs")
        sim = method.similarity_matrix(q, r)
        sims[name] = sim
        report["methods"][name] = {"precision_at_full_recall": precision_at_full_recall(sim, data.ground_truth),
                                   "pr_curve": pr_curve(sim, data.ground_truth)}
    return report, sims


def _weights_tag(weights: str | None, edge_model: str | None) -> str:
    return hashlib.sha1(f"{weights}|{edge_model}".encode()).hexdigest()[:8]


def table_3_1(report: dict) -> str:
    """The seed's Table 3.1 layout: one row per method, precision (%) at 100 % recall per dataset."""
    lines = [f"| Method | {report['dataset']} |", "| --- | ---: |"]
    for name, m in report["methods"].items():
        lines.append(f"| {name} | {100.0 * m['precision_at_full_recall']:.1f} |")
    return "\n".join(lines)


def plot_pr(report: dict, target: str | os.PathLike[str]) -> None:
    """Precision–recall curves of every method (PNG, atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    for name, m in report["methods"].items():
        curve = np.asarray(m["pr_curve"])
        ax.plot(curve[:, 0], curve[:, 1], label=f"{name} ({100 * m['precision_at_full_recall']:.1f} %)")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{report['dataset']}: best/second-best ratio threshold", fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


def plot_similarity(sim: np.ndarray, title: str, target: str | os.PathLike[str]) -> None:
    """The (n_q, n_r) similarity matrix as an image with each query's best reference marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 4.5))
    im = ax.imshow(sim, cmap="viridis", aspect="auto", interpolation="nearest")
    best = sim.argmax(axis=1)
    ax.plot(best, np.arange(len(best)), "r.", markersize=2, label="best reference")
    ax.set_xlabel("reference image")
    ax.set_ylabel("query image")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper right")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


def write_outputs(report: dict, sims: dict[str, np.ndarray], json_path: str | os.PathLike[str],
                  plot_path: str | os.PathLike[str] | None = None) -> list[Path]:
    """Write the JSON, the similarity matrices (``.npz`` + one PNG per method), the table and the PR plot."""
    json_path = Path(json_path)
    write_json(json_path, report)
    written = [json_path]
    with atomic_path(json_path.with_name(json_path.stem + "_similarity.npz"), suffix=".npz") as tmp:
        np.savez_compressed(tmp, **{k.replace("-", "_"): v for k, v in sims.items()})
    written.append(json_path.with_name(json_path.stem + "_similarity.npz"))
    table = json_path.with_name(json_path.stem + "_table.md")
    with atomic_open(table) as fh:
        fh.write(f"Precision (%) at 100 % recall\n\n{table_3_1(report)}\n")
    written.append(table)
    for name, sim in sims.items():
        target = json_path.with_name(f"{json_path.stem}_similarity_{name}.png")
        plot_similarity(sim, f"{report['dataset']}: {name} similarity", target)
        written.append(target)
    if plot_path:
        plot_pr(report, plot_path)
        written.append(Path(plot_path))
    return written


def run_ldd_filter(dataset_dir: str | os.PathLike[str], method: str = "LDD-25", max_frames: int = 20,
                   cache_dir: str | os.PathLike[str] | None = None, backbone: str = "efficientnet-lite0",
                   weights: str | None = None, device: str | None = None, edge_model: str | None = None,
                   ldd_rule: str = "best-pair") -> dict:
    """The dataset's queries as a route through its references, filtered with ``LDDModel`` (see
    :mod:`evaluation.ldd.sequence_filter`); descriptors come from the same cache as :func:`run_ldd_eval`."""
    from evaluation.ldd.sequence_filter import filter_accuracy

    if not method.endswith(("LDD-25", "LDD-50")):
        raise DataError(f"--filter-method {method!r}: expected an LDD variant (LDD-25, LDD-50, vLDD-25, vLDD-50)")
    data = load_pair_dataset(dataset_dir)
    impl = build_methods([method], backbone, weights, device, edge_model)[method]
    sub = None if cache_dir is None else Path(cache_dir) / f"{method}-{backbone}-{_weights_tag(weights, edge_model)}"
    q = describe_all(impl, data.queries, sub, f"{method} queries")
    r = describe_all(impl, data.refs, sub, f"{method} refs")
    return {"method": method, **filter_accuracy(q, r, data.ground_truth, max_frames, rule=ldd_rule)}
