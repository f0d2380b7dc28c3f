"""Image processing behind the image observation models: CNN backbones, Edge Boxes proposals, the LDD
extractor, place-recognition baselines (CLM, CWI, dense SIFT, GIST) and BSD-CNN training.

These modules import torch and OpenCV; the likelihoods they feed
(:class:`observation_models.SoftBSDModel`, :class:`observation_models.LDDModel`)
do not.
"""
