"""LDD descriptors and their section-wise matching (numpy and numba only: no torch).

A landmark distribution descriptor holds, per vertical section of an image
(left, centre, right), the unit feature vectors and boxes of its landmark
proposals. Similarity of two descriptors: the sum over the three sections of
the best cosine pair (one query landmark, one reference landmark of that
section), with no landmark used twice: sections overlap, so a box can sit in
two of them, and it serves at most one section's pair (pairs are fixed best
first). A section where either side has no landmark scores 0, so the
similarity lies in [-3, 3]. The alternative rule ``"greedy-mean"`` (mean
cosine of a one-to-one matching of all landmarks in each section) is kept for
comparison.

The descriptors are computed from images by
:class:`observation_models.images.ldd.LDDExtractor`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from maps.atomic import atomic_path
from maps.errors import DataError

N_SECTIONS = 3


@dataclass
class LDDescriptor:
    """Landmarks of one image, per section.

    Attributes
    ----------
    features
        Per section an (k_s, dim) float32 array of unit vectors (k_s may be 0).
    boxes
        Per section the (k_s, 4) int32 ``x, y, w, h`` boxes.
    centre_x
        Column the sections were centred on.
    """

    features: list[np.ndarray]
    boxes: list[np.ndarray]
    centre_x: float
    image_shape: tuple[int, int] = (0, 0)
    name: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def counts(self) -> tuple[int, ...]:
        return tuple(int(f.shape[0]) for f in self.features)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the descriptor to ``.npz`` atomically."""
        arrays = {f"f{s}": self.features[s] for s in range(N_SECTIONS)}
        arrays.update({f"b{s}": self.boxes[s] for s in range(N_SECTIONS)})
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez(tmp, centre_x=np.float64(self.centre_x), image_shape=np.asarray(self.image_shape),
                     name=np.array(self.name), **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LDDescriptor:
        try:
            with np.load(path, allow_pickle=False) as d:
                return cls([d[f"f{s}"] for s in range(N_SECTIONS)], [d[f"b{s}"] for s in range(N_SECTIONS)],
                           float(d["centre_x"]), tuple(int(v) for v in d["image_shape"]), str(d["name"]))
        except Exception as exc:
            raise DataError(f"{path}: not a readable LDD descriptor cache ({exc})") from exc


# --------------------------------------------------------------------------- matching
MATCH_RULES: tuple[str, ...] = ("best-pair", "greedy-mean")


def landmark_ids(desc: LDDescriptor) -> list[np.ndarray]:
    """Per section, an id per landmark; the same box in two overlapping sections gets the same id."""
    ids, seen = [], {}
    for s, (f, b) in enumerate(zip(desc.features, desc.boxes)):
        if len(b) != len(f):  # no boxes recorded: every landmark is distinct
            ids.append(np.array([seen.setdefault((s, k), len(seen)) for k in range(len(f))], dtype=np.int64))
        else:
            ids.append(np.array([seen.setdefault(tuple(int(v) for v in box), len(seen)) for box in b], dtype=np.int64))
    return ids


@dataclass
class PackedDescriptors:
    """Descriptors padded into arrays for batched matching.

    Attributes
    ----------
    features
        (n, 3, K, dim) float32, zero rows beyond ``counts``.
    counts
        (n, 3) int64 landmarks per section.
    ids
        (n, 3, K) int64 landmark identity (shared by a box present in two sections), -1 padding.
    """

    features: np.ndarray
    counts: np.ndarray
    ids: np.ndarray

    @classmethod
    def pack(cls, descs: Sequence[LDDescriptor]) -> PackedDescriptors:
        if not descs:
            raise DataError("no LDD descriptors to pack")
        dim = next((f.shape[1] for d in descs for f in d.features if f.ndim == 2), 1024)
        kmax = max(1, max(max(d.counts) for d in descs))
        feats = np.zeros((len(descs), N_SECTIONS, kmax, dim), np.float32)
        counts = np.zeros((len(descs), N_SECTIONS), np.int64)
        ids = np.full((len(descs), N_SECTIONS, kmax), -1, np.int64)
        for i, d in enumerate(descs):
            for s, (f, lid) in enumerate(zip(d.features, landmark_ids(d))):
                feats[i, s, : len(f)] = f
                counts[i, s] = len(f)
                ids[i, s, : len(f)] = lid
        return cls(feats, counts, ids)


@numba.njit(cache=True)
def _best_pairs(cos: np.ndarray, ca: np.ndarray, cb: np.ndarray, ia: np.ndarray, ib: np.ndarray) -> float:
    """Sum over sections of the best cosine pair, no landmark (id) used by two sections' pairs.

    cos: (3, K, K) for one (query, reference) pair. Sections are served best
    pair first: the globally highest pair fixes its section and its two
    landmarks, then the next highest among the remaining sections and
    unused landmarks, and so on; a section left without a pair scores 0.
    """
    n_sec = cos.shape[0]
    done = np.zeros(n_sec, np.bool_)
    used_a = np.full(n_sec, -2, np.int64)
    used_b = np.full(n_sec, -2, np.int64)
    total = 0.0
    for k in range(n_sec):
        best, bs, bi, bj = -np.inf, -1, -1, -1
        for s in range(n_sec):
            if done[s]:
                continue
            for i in range(ca[s]):
                la = ia[s, i]
                if la == used_a[0] or la == used_a[1] or la == used_a[2]:
                    continue
                for j in range(cb[s]):
                    lb = ib[s, j]
                    if lb == used_b[0] or lb == used_b[1] or lb == used_b[2]:
                        continue
                    if cos[s, i, j] > best:
                        best, bs, bi, bj = cos[s, i, j], s, i, j
        if bs < 0:
            break
        done[bs] = True
        used_a[k], used_b[k] = ia[bs, bi], ib[bs, bj]
        total += best
    return total


@numba.njit(cache=True)
def _greedy_mean(cos: np.ndarray, ka: int, kb: int) -> float:
    """Mean cosine of the greedy one-to-one matching of a (ka, kb) block (0 if empty)."""
    if ka == 0 or kb == 0:
        return 0.0
    used_a = np.zeros(ka, np.bool_)
    used_b = np.zeros(kb, np.bool_)
    total = 0.0
    n = min(ka, kb)
    for _ in range(n):
        best, bi, bj = -np.inf, -1, -1
        for i in range(ka):
            if used_a[i]:
                continue
            for j in range(kb):
                if not used_b[j] and cos[i, j] > best:
                    best, bi, bj = cos[i, j], i, j
        used_a[bi] = True
        used_b[bj] = True
        total += best
    return total / n


@numba.njit(cache=True)
def _scores(cos: np.ndarray, ca: np.ndarray, cb: np.ndarray, ia: np.ndarray, ib: np.ndarray,
            greedy_mean: bool) -> np.ndarray:
    """cos: (na, nb, 3, K, K); counts (n, 3); ids (n, 3, K) → (na, nb) similarities."""
    na, nb = cos.shape[0], cos.shape[1]
    out = np.zeros((na, nb))
    for a in range(na):
        for b in range(nb):
            if greedy_mean:
                for s in range(cos.shape[2]):
                    out[a, b] += _greedy_mean(cos[a, b, s], ca[a, s], cb[b, s])
            else:
                out[a, b] = _best_pairs(cos[a, b], ca[a], cb[b], ia[a], ib[b])
    return out


def similarity_matrix(queries: PackedDescriptors | Sequence[LDDescriptor],
                      refs: PackedDescriptors | Sequence[LDDescriptor], rule: str = "best-pair",
                      chunk: int = 16) -> np.ndarray:
    """(n_queries, n_refs) LDD similarities.

    Parameters
    ----------
    rule
        ``"best-pair"`` (default, the seed's rule): sum over the three sections
        of the best cosine pair, a landmark shared by overlapping sections used
        by at most one of them. ``"greedy-mean"``: per section, the mean cosine
        of a greedy one-to-one matching of all landmarks, summed over sections.
        Both give 0 for a section where either side has no landmark.
    """
    if rule not in MATCH_RULES:
        raise DataError(f"unknown LDD matching rule {rule!r}; expected one of {MATCH_RULES}")
    q = queries if isinstance(queries, PackedDescriptors) else PackedDescriptors.pack(queries)
    r = refs if isinstance(refs, PackedDescriptors) else PackedDescriptors.pack(refs)
    kq, kr = q.features.shape[2], r.features.shape[2]
    if q.features.shape[3] != r.features.shape[3]:
        raise DataError(f"LDD descriptors of different sizes: {q.features.shape[3]} vs {r.features.shape[3]}")
    out = np.zeros((q.features.shape[0], r.features.shape[0]))
    for start in range(0, q.features.shape[0], chunk):  # chunks bound the (na, nb, 3, K, K) block
        sl = slice(start, start + chunk)
        qa = q.features[sl]
        na, nb, dim = qa.shape[0], r.features.shape[0], qa.shape[3]
        cos = np.empty((na, nb, N_SECTIONS, kq, kr), np.float32)
        for s in range(N_SECTIONS):  # one BLAS product per section (einsum would not use BLAS here)
            prod = qa[:, s].reshape(na * kq, dim) @ r.features[:, s].reshape(nb * kr, dim).T
            cos[:, :, s] = prod.reshape(na, kq, nb, kr).transpose(0, 2, 1, 3)
        out[sl] = _scores(cos, q.counts[sl], r.counts, q.ids[sl], r.ids, rule == "greedy-mean")
    return out
