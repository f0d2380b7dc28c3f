"""Observation models: log-likelihoods of what a sensor measures, over the states of a location graph.

Per-state evidence (:class:`ObservationModel`) and the image processing that
feeds some of them (:mod:`observation_models.images`: CNN backbones, Edge
Boxes proposals, the LDD extractor, place-recognition baselines, BSD-CNN
training) live apart: the likelihood classes here import no torch.
"""

from observation_models.base import ObservationModel, Tempered
from observation_models.bsd import BSDModel, ConfusionBSDModel, RawConfusionBSDModel
from observation_models.embedding import EmbeddingModel
from observation_models.fused import FusedModel, MixtureModel
from observation_models.ldd_model import LDDModel
from observation_models.soft_bsd import SoftBSDModel
from observation_models.turns import TurnModel

__all__ = ["BSDModel", "ConfusionBSDModel", "EmbeddingModel", "FusedModel", "LDDModel", "MixtureModel",
           "ObservationModel", "RawConfusionBSDModel", "SoftBSDModel", "Tempered", "TurnModel"]
