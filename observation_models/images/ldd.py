"""The landmark distribution descriptor (LDD) extractor: proposals, CNN crop features, random projection.

An image is split into three vertical sections (left, centre, right; each half
the image width, 50 % overlap) centred on the image centre or, for vLDD, on
the detected vanishing point. Edge Boxes proposals lying wholly inside a
section are ranked by score and the top 10-15-10 (LDD-25) or 15-20-15 (LDD-50)
kept. Every crop goes through the backbone (all crops of an image in one
batch); the flattened mid-level map is reduced to 1024-d by an Achlioptas
sparse random projection (entries √3·{+1, 0, −1} with probabilities 1/6, 2/3,
1/6, fixed seed) and L2-normalised.

The descriptors and their matching live in :mod:`observation_models.ldd_matching`
(no torch), so the likelihood :class:`observation_models.LDDModel` needs none.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from maps.errors import DataError
from observation_models.images.backbones import Backbone
from observation_models.images.proposals import (
    EdgeBoxProposer,
    boxes_in_sections,
    check_image,
    section_bounds,
    vanishing_point_x,
)
from observation_models.ldd_matching import LDDescriptor

LDD_25 = (10, 15, 10)
LDD_50 = (15, 20, 15)


@functools.lru_cache(maxsize=8)
def achlioptas_matrix(d_in: int, d_out: int = 1024, seed: int = 0) -> np.ndarray:
    """The (d_in, d_out) sparse random projection of Achlioptas (2003), float32, fixed seed.

    Entries are √3 · {+1, 0, −1} with probabilities 1/6, 2/3, 1/6, scaled by
    1/√d_out so that norms are preserved in expectation. Read-only and cached.
    """
    rng = np.random.default_rng(seed)
    signs = rng.choice(np.array([1, 0, -1], dtype=np.int8), size=(d_in, d_out), p=[1 / 6, 2 / 3, 1 / 6])
    mat = signs.astype(np.float32) * np.float32(np.sqrt(3.0 / d_out))
    mat.flags.writeable = False
    return mat


@dataclass(frozen=True)
class LDDConfig:
    """Settings of an LDD extractor (they key the descriptor cache).

    Attributes
    ----------
    counts
        Proposals kept per section (left, centre, right).
    vanishing_point
        Centre the sections on the detected vanishing point (vLDD).
    crop_size
        Side crops are resized to before the backbone.
    dim, seed
        Projection size and seed.
    max_boxes
        Edge Boxes candidates before the section filter.
    """

    counts: tuple[int, int, int] = LDD_25
    vanishing_point: bool = False
    crop_size: int = 64
    dim: int = 1024
    seed: int = 0
    max_boxes: int = 300



class CropEncoder:
    """Crops → backbone mid-level map → flatten → Achlioptas projection → unit vectors."""

    def __init__(self, backbone: Backbone, crop_size: int = 64, dim: int = 1024, seed: int = 0) -> None:
        self.backbone = backbone.eval()
        self.crop_size, self.dim, self.seed = int(crop_size), int(dim), int(seed)
        self._proj: torch.Tensor | None = None

    def _project(self, fmap: torch.Tensor) -> np.ndarray:
        flat = fmap.reshape(fmap.shape[0], -1).float()
        if self._proj is None or self._proj.shape[0] != flat.shape[1]:
            self._proj = torch.from_numpy(achlioptas_matrix(flat.shape[1], self.dim, self.seed).copy()).to(flat.device)
        out = (flat @ self._proj.to(flat.device)).cpu().numpy()
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        return (out / np.maximum(norm, 1e-12)).astype(np.float32)

    @torch.inference_mode()
    def encode(self, crops: Sequence[np.ndarray], batched: bool = True) -> np.ndarray:
        """(len(crops), dim) float32 unit vectors; ``batched=False`` is the naive per-crop loop."""
        if len(crops) == 0:
            return np.zeros((0, self.dim), np.float32)
        if not batched:
            return np.concatenate([self.encode([c]) for c in crops])
        fmap, _ = self.backbone(self.backbone.preprocess(crops, self.crop_size))
        return self._project(fmap)


class LDDExtractor:
    """Compute LDD descriptors (:func:`evaluation.ldd.place_recognition.describe_all` caches them per image).

    Parameters
    ----------
    backbone
        Feature extractor (:func:`observation_models.images.backbones.load_backbone`).
    config
        :class:`LDDConfig`.
    proposer
        Edge Boxes proposer (default: gradient edges).
    """

    def __init__(self, backbone: Backbone, config: LDDConfig = LDDConfig(), proposer: EdgeBoxProposer | None = None
                 ) -> None:
        self.config = config
        self.proposer = proposer or EdgeBoxProposer(max_boxes=config.max_boxes)
        self.encoder = CropEncoder(backbone, config.crop_size, config.dim, config.seed)

    def describe(self, image: np.ndarray, name: str = "image", batched: bool = True) -> LDDescriptor:
        """Descriptor of one BGR image.

        Raises
        ------
        DataError
            Image too small, or Edge Boxes found no proposal at all.
        """
        image = check_image(image, name)
        h, w = image.shape[:2]
        boxes, _ = self.proposer.propose(image)
        if len(boxes) == 0:
            raise DataError(f"{name}: Edge Boxes found no proposal (blank or featureless image?)")
        cx = vanishing_point_x(image) if self.config.vanishing_point else None
        bounds = section_bounds(w, cx)
        picks = boxes_in_sections(boxes, bounds, self.config.counts)
        unique, inverse = np.unique(np.concatenate(picks), return_inverse=True)
        crops = [image[y:y + bh, x:x + bw] for x, y, bw, bh in boxes[unique]]
        feats = self.encoder.encode(crops, batched=batched)
        splits = np.cumsum([len(p) for p in picks])[:-1]
        per_section = np.split(inverse, splits)
        return LDDescriptor([feats[i] for i in per_section], [boxes[p] for p in picks],
                            float(w / 2.0 if cx is None else bounds[1].mean()), (h, w), name)
