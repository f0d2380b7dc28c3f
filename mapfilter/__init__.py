"""mapfilter: localisation on 2-D maps from weak observations (filters and matchers).

A filter is a graph, a motion model, any number of observation models (per-state
evidence) and any number of transition models (what is measured between two
observations); the same :class:`HistogramFilter` and :class:`ParticleFilter`
run on sparse (10–15 m) and dense (1–2 m) maps.
"""

from mapfilter.belief import Belief
from mapfilter.collect import (
           BatchResult,
           Collector,
           Entropy,
           Estimate,
           LogEvidence,
           MaxProbability,
           ModeMean,
           Reinitialised,
           StateProbability,
           TopK,
)
from mapfilter.histogram import HistogramFilter
from mapfilter.histogram_numpy import NumpyHistogramFilter
from mapfilter.motion import Chain, MotionModel, NoUTurn, UniformSuccessors
from mapfilter.odometry import OdometryMotion
from mapfilter.particle import ParticleFilter
from mapfilter.route_search import EmbeddingRouteMatcher, HammingRouteMatcher, RouteSearchMatcher, RouteSearchResult
from mapfilter.viterbi import ViterbiMatcher, ViterbiResult
from maps.errors import DataError

__version__ = "0.2.0"

__all__ = ["BatchResult", "Belief", "Chain", "Collector", "DataError", "EmbeddingRouteMatcher", "Entropy", "Estimate",
           "HammingRouteMatcher", "HistogramFilter", "LogEvidence", "MaxProbability", "ModeMean", "MotionModel",
           "NoUTurn", "NumpyHistogramFilter", "OdometryMotion", "ParticleFilter", "Reinitialised", "RouteSearchMatcher", "RouteSearchResult", "StateProbability", "TopK",
           "UniformSuccessors", "ViterbiMatcher", "ViterbiResult", "__version__"]
