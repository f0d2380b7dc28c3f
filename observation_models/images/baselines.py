"""Image place-recognition baselines of the seed (§3.2.3): CLM, CWI, dense SIFT, GIST-like.

Each baseline is a small class with ``name``, ``describe(image, name) ->
descriptor`` and ``similarity_matrix(queries, refs) -> (n_q, n_r)``, the same
contract as :class:`LDDMethod`, so the evaluation treats all of them alike.

* **CLM** (convnet landmarks, Sünderhauf et al. 2015): the top 25 or 50 Edge
  Boxes over the whole image, each encoded like an LDD landmark. Every query
  landmark is compared with every reference landmark (all pairs); its best
  match by cosine counts, weighted by the box-shape similarity
  ``exp(-½(|w_a - w_b| / max(w_a, w_b) + |h_a - h_b| / max(h_a, h_b)))``,
  and the sum is normalised by ``√(n_a n_b)`` (our reading of eq. 3.6–3.7).
* **CWI** (CNN whole image): the flattened mid-level map of the whole image,
  cosine similarity.
* **SIFT**: OpenCV SIFT descriptors on a dense grid (no detection),
  concatenated, cosine similarity.
* **GIST-like**: Gabor energies (4 scales × 8 orientations) averaged over a
  4×4 grid (512-d), cosine similarity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from maps.errors import DataError
from observation_models.images.backbones import Backbone
from observation_models.images.ldd import CropEncoder, LDDConfig, LDDExtractor
from observation_models.images.proposals import EdgeBoxProposer, check_image
from observation_models.ldd_matching import LDDescriptor, similarity_matrix


def _unit(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32).reshape(-1)
    return x / max(float(np.linalg.norm(x)), 1e-12)


def cosine_matrix(queries: Sequence[np.ndarray], refs: Sequence[np.ndarray]) -> np.ndarray:
    """(n_q, n_r) cosine similarities of global descriptors."""
    q = np.stack([_unit(d) for d in queries])
    r = np.stack([_unit(d) for d in refs])
    return (q @ r.T).astype(np.float64)


class LDDMethod:
    """LDD (or vLDD) as an evaluation method; see :mod:`observation_models.images.ldd`."""

    def __init__(self, name: str, backbone: Backbone, config: LDDConfig, proposer: EdgeBoxProposer | None = None,
                 rule: str = "best-pair"):
        self.name, self.rule = name, rule
        self.extractor = LDDExtractor(backbone, config, proposer)

    def describe(self, image: np.ndarray, name: str = "image") -> LDDescriptor:
        return self.extractor.describe(image, name)

    def similarity_matrix(self, queries: Sequence[LDDescriptor], refs: Sequence[LDDescriptor]) -> np.ndarray:
        return similarity_matrix(queries, refs, self.rule)


@dataclass
class CLMDescriptor:
    """Landmarks over the whole image: (k, dim) unit features and (k, 4) boxes."""

    features: np.ndarray
    boxes: np.ndarray


class CLM:
    """Convnet landmarks with ``n_proposals`` boxes over the whole image."""

    def __init__(self, backbone: Backbone, n_proposals: int = 25, crop_size: int = 64, dim: int = 1024,
                 seed: int = 0, proposer: EdgeBoxProposer | None = None) -> None:
        self.name = f"CLM-{n_proposals}"
        self.n = int(n_proposals)
        self.proposer = proposer or EdgeBoxProposer()
        self.encoder = CropEncoder(backbone, crop_size, dim, seed)

    def describe(self, image: np.ndarray, name: str = "image") -> CLMDescriptor:
        image = check_image(image, name)
        boxes, _ = self.proposer.propose(image)
        if len(boxes) == 0:
            raise DataError(f"{name}: Edge Boxes found no proposal (blank or featureless image?)")
        boxes = boxes[: self.n]
        crops = [image[y:y + h, x:x + w] for x, y, w, h in boxes]
        return CLMDescriptor(self.encoder.encode(crops), boxes)

    def similarity_matrix(self, queries: Sequence[CLMDescriptor], refs: Sequence[CLMDescriptor]) -> np.ndarray:
        out = np.zeros((len(queries), len(refs)))
        rf = [r.features for r in refs]
        for a, q in enumerate(queries):
            for b, r in enumerate(refs):
                out[a, b] = clm_similarity(q.features, q.boxes, rf[b], r.boxes)
        return out


def clm_similarity(fa: np.ndarray, ba: np.ndarray, fb: np.ndarray, bb: np.ndarray) -> float:
    """CLM score of two landmark sets (see the module docstring); 0 if either is empty."""
    if len(fa) == 0 or len(fb) == 0:
        return 0.0
    cos = fa @ fb.T
    best = cos.argmax(axis=1)
    wa, ha = ba[:, 2].astype(np.float64), ba[:, 3].astype(np.float64)
    wb, hb = bb[best, 2].astype(np.float64), bb[best, 3].astype(np.float64)
    shape = np.exp(-0.5 * (np.abs(wa - wb) / np.maximum(wa, wb) + np.abs(ha - hb) / np.maximum(ha, hb)))
    return float((cos[np.arange(len(fa)), best] * shape).sum() / np.sqrt(len(fa) * len(fb)))


class CWI:
    """Whole-image CNN features: the flattened mid-level map at the backbone's input size."""

    name = "CWI"

    def __init__(self, backbone: Backbone) -> None:
        self.backbone = backbone.eval()

    @torch.inference_mode()
    def describe(self, image: np.ndarray, name: str = "image") -> np.ndarray:
        image = check_image(image, name)
        fmap, _ = self.backbone(self.backbone.preprocess([image]))
        return _unit(fmap.cpu().numpy())

    def similarity_matrix(self, queries: Sequence[np.ndarray], refs: Sequence[np.ndarray]) -> np.ndarray:
        return cosine_matrix(queries, refs)


class DenseSIFT:
    """SIFT on a regular grid of ``step``-pixel cells over the image resized to ``size``."""

    name = "SIFT"

    def __init__(self, size: tuple[int, int] = (160, 120), step: int = 16) -> None:
        self.size, self.step = size, int(step)
        self._sift = cv2.SIFT_create()

    def describe(self, image: np.ndarray, name: str = "image") -> np.ndarray:
        image = check_image(image, name)
        gray = cv2.cvtColor(cv2.resize(image, self.size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY)
        w, h = self.size
        s = self.step
        kps = [cv2.KeyPoint(float(x), float(y), float(s)) for y in range(s // 2, h, s) for x in range(s // 2, w, s)]
        _, desc = self._sift.compute(gray, kps)
        desc = desc / np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)  # per cell, like RootSIFT-less
        return _unit(desc)

    def similarity_matrix(self, queries: Sequence[np.ndarray], refs: Sequence[np.ndarray]) -> np.ndarray:
        return cosine_matrix(queries, refs)


class GIST:
    """GIST-like descriptor: Gabor energies, 4 scales × 8 orientations, on a 4×4 grid (512-d)."""

    name = "GIST"

    def __init__(self, size: int = 128, scales: Sequence[float] = (2.0, 4.0, 8.0, 16.0), n_orient: int = 8,
                 grid: int = 4) -> None:
        self.size, self.grid = int(size), int(grid)
        self._bank = []
        for lam in scales:
            for k in range(n_orient):
                kern = cv2.getGaborKernel((0, 0), sigma=0.56 * lam, theta=np.pi * k / n_orient, lambd=lam,
                                          gamma=1.0, psi=0.0, ktype=cv2.CV_32F)
                kern_q = cv2.getGaborKernel((0, 0), sigma=0.56 * lam, theta=np.pi * k / n_orient, lambd=lam,
                                            gamma=1.0, psi=np.pi / 2, ktype=cv2.CV_32F)
                self._bank.append((kern - kern.mean(), kern_q))

    def describe(self, image: np.ndarray, name: str = "image") -> np.ndarray:
        image = check_image(image, name)
        gray = cv2.cvtColor(cv2.resize(image, (self.size, self.size), interpolation=cv2.INTER_AREA),
                            cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
        gray = (gray - gray.mean()) / (gray.std() + 1e-6)  # contrast normalisation (illumination)
        g, c = self.grid, self.size // self.grid
        feats = []
        for even, odd in self._bank:
            energy = np.hypot(cv2.filter2D(gray, -1, even), cv2.filter2D(gray, -1, odd))
            feats.append(energy[: g * c, : g * c].reshape(g, c, g, c).mean(axis=(1, 3)).ravel())
        return _unit(np.concatenate(feats))

    def similarity_matrix(self, queries: Sequence[np.ndarray], refs: Sequence[np.ndarray]) -> np.ndarray:
        return cosine_matrix(queries, refs)
