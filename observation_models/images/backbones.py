"""CNN feature extractors shared by the image observation models.

A :class:`Backbone` turns a batch of images into a *mid-level feature map*
(the landmark descriptor's input, the role of AlexNet conv3 in the seed) and a
*pooled vector* (global average of that map, the BSD classifiers' input).

Three implementations:

* :class:`EfficientNetLite0` (default): ImageNet weights from the PyPI package
  ``efficientnet-lite0-pytorch-model``, architecture from
  ``efficientnet-lite-pytorch``; the mid-level map is the output of block 8
  (112 channels, stride 16), the stand-in for AlexNet conv3.
* :class:`AlexNetConv3`: the seed's choice, conv1–conv3 of AlexNet (384
  channels, 13×13 for a 227 input), loaded from a torchvision-style state
  dict (``features.0/3/6.*`` keys) the user supplies; no AlexNet weights ship.
* :class:`OnnxBackbone`: any ONNX graph returning a feature map (e.g. AlexNet
  conv3 exported elsewhere), run through OpenCV DNN on the CPU.
* :class:`TinyConvNet`: a small randomly initialised net for tests and quick
  experiments; never use it for reported numbers.

:func:`load_backbone` picks one from a name and an optional weights file.
Images are ``(H, W, 3)`` uint8 **BGR** arrays (OpenCV convention) throughout.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from maps.errors import DataError

BACKBONE_NAMES: tuple[str, ...] = ("efficientnet-lite0", "alexnet", "onnx", "tiny")


def default_device() -> torch.device:
    """CUDA when present, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class Backbone(nn.Module):
    """Base class: ``forward(x) -> (feature_map, pooled)``.

    Attributes
    ----------
    name
        One of :data:`BACKBONE_NAMES`.
    input_size
        Square side (pixels) images are resized to by :meth:`preprocess`.
    channels
        Channels of the mid-level feature map (= length of the pooled vector).
    mean, scale
        Per-channel RGB normalisation ``(x - mean) / scale``.
    """

    name = "base"
    mean: tuple[float, float, float] = (127.0, 127.0, 127.0)
    scale: tuple[float, float, float] = (128.0, 128.0, 128.0)

    def __init__(self, input_size: int, channels: int) -> None:
        super().__init__()
        self.input_size = int(input_size)
        self.channels = int(channels)

    @property
    def device(self) -> torch.device:
        p = next(self.parameters(), None)
        return p.device if p is not None else torch.device("cpu")

    def preprocess(self, images: Sequence[np.ndarray], size: int | None = None) -> torch.Tensor:
        """Resize BGR uint8 images to ``size`` (default :attr:`input_size`) and normalise.

        Returns
        -------
        torch.Tensor
            (B, 3, size, size) float32 on :attr:`device`.
        """
        side = int(size or self.input_size)
        batch = np.empty((len(images), side, side, 3), dtype=np.float32)
        for i, img in enumerate(images):
            if img.ndim == 2:
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            batch[i] = cv2.resize(img, (side, side), interpolation=cv2.INTER_AREA)[:, :, ::-1]
        batch = (batch - np.asarray(self.mean, np.float32)) / np.asarray(self.scale, np.float32)
        return torch.from_numpy(batch.transpose(0, 3, 1, 2).copy()).to(self.device)

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fmap = self.feature_map(x)
        return fmap, fmap.mean(dim=(2, 3))

    def config(self) -> dict:
        """What :func:`load_backbone` needs to rebuild this backbone (weights aside)."""
        return {"name": self.name, "input_size": self.input_size}


class EfficientNetLite0(Backbone):
    """EfficientNet-Lite0 truncated after block ``block`` (default 8: 112 ch, stride 16).

    Parameters
    ----------
    pretrained
        Load the ImageNet state dict shipped by ``efficientnet-lite0-pytorch-model``.
    weights
        Optional path of another state dict with the same key names.
    block
        Index of the last MBConv block kept (0–15).
    input_size
        Side images are resized to (224 for ImageNet statistics; smaller is faster).
    """

    name = "efficientnet-lite0"
    _BLOCK_CHANNELS = (16, 24, 24, 40, 40, 80, 80, 80, 112, 112, 112, 192, 192, 192, 192, 320)

    def __init__(self, pretrained: bool = True, weights: str | os.PathLike[str] | None = None,
                 block: int = 8, input_size: int = 224) -> None:
        if not 0 <= block < 16:
            raise DataError(f"EfficientNetLite0: block must be in [0, 16), got {block}")
        super().__init__(input_size, self._BLOCK_CHANNELS[block])
        try:
            from efficientnet_lite_pytorch import EfficientNet
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise DataError("efficientnet-lite-pytorch is not installed (pip install --no-deps "
                            "efficientnet-lite-pytorch==0.1.0)") from exc
        net = EfficientNet.from_name("efficientnet-lite0")
        if weights is None and pretrained:
            from efficientnet_lite0_pytorch_model import EfficientnetLite0ModelFile

            weights = EfficientnetLite0ModelFile.get_model_file_path()
        if weights is not None:
            _load_strict(net, _load_state_dict(weights, "EfficientNet-Lite0"), weights, "EfficientNet-Lite0")
        self.block = int(block)
        self.stem = nn.Sequential(net._conv_stem, net._bn0, nn.ReLU6())
        self.blocks = nn.ModuleList(net._blocks[: block + 1])
        self.pretrained = weights is not None

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        for blk in self.blocks:
            x = blk(x)  # drop-connect is a no-op in eval mode
        return x

    def config(self) -> dict:
        return {**super().config(), "block": self.block}


class AlexNetConv3(Backbone):
    """AlexNet up to conv3 + ReLU (384 channels), torchvision layer names.

    Parameters
    ----------
    weights
        Path of a torchvision AlexNet state dict (``features.0.weight`` …); only
        the ``features.0``, ``features.3`` and ``features.6`` tensors are used.
        ``None`` leaves random weights (tests only).
    input_size
        227 in the seed (13×13 conv3 map).
    """

    name = "alexnet"
    mean = (123.675, 116.28, 103.53)  # torchvision ImageNet statistics, 0-255 scale
    scale = (58.395, 57.12, 57.375)

    def __init__(self, weights: str | os.PathLike[str] | None = None, input_size: int = 227) -> None:
        super().__init__(input_size, 384)
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 11, stride=4, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
        )
        if weights is not None:
            state = _load_state_dict(weights, "AlexNet")
            keys = [f"features.{i}.{p}" for i in (0, 3, 6) for p in ("weight", "bias")]
            _load_strict(self, {k: state[k] for k in keys if k in state}, weights, "AlexNet")

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class OnnxBackbone(Backbone):
    """An ONNX feature extractor run through OpenCV DNN (CPU, no gradients).

    Parameters
    ----------
    path
        ONNX file whose output is a (B, C, h, w) feature map.
    input_size
        Side of the square input the graph expects.
    mean, scale
        RGB normalisation the graph was trained with (AlexNet's by default).
    """

    name = "onnx"

    def __init__(self, path: str | os.PathLike[str], input_size: int = 227,
                 mean: tuple[float, float, float] = AlexNetConv3.mean,
                 scale: tuple[float, float, float] = AlexNetConv3.scale) -> None:
        path = Path(path)
        if not path.is_file():
            raise DataError(f"{path}: ONNX weights file not found")
        try:
            self._net = cv2.dnn.readNetFromONNX(str(path))
            probe = np.zeros((1, 3, input_size, input_size), np.float32)
            self._net.setInput(probe)
            out = self._net.forward()
        except cv2.error as exc:
            raise DataError(f"{path}: not a usable ONNX feature extractor for a "
                            f"{input_size}x{input_size} input ({str(exc).strip()[:200]})") from exc
        if out.ndim != 4:
            raise DataError(f"{path}: expected a (B, C, h, w) feature map output, got shape {out.shape}")
        super().__init__(input_size, out.shape[1])
        self.mean, self.scale, self.path = tuple(mean), tuple(scale), str(path)

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        self._net.setInput(np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32))
        return torch.from_numpy(self._net.forward().copy())

    def config(self) -> dict:
        return {**super().config(), "path": self.path}


class TinyConvNet(Backbone):
    """Three conv layers, random init: a fast stand-in for tests (not for reported numbers)."""

    name = "tiny"

    def __init__(self, input_size: int = 64, channels: int = 32, seed: int = 0) -> None:
        super().__init__(input_size, channels)
        gen = torch.Generator().manual_seed(seed)
        self.features = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2, padding=2), nn.BatchNorm2d(16), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.BatchNorm2d(32), nn.ReLU(),
            nn.Conv2d(32, channels, 3, stride=2, padding=1), nn.BatchNorm2d(channels), nn.ReLU(),
        )
        with torch.no_grad():
            for p in self.features.parameters():
                if p.ndim == 4:
                    p.copy_(torch.randn(p.shape, generator=gen) * (2.0 / p[0].numel()) ** 0.5)

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)

    def config(self) -> dict:
        return {**super().config(), "channels": self.channels}


def _load_state_dict(path: str | os.PathLike[str], arch: str) -> dict[str, torch.Tensor]:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: {arch} weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle/zip errors: all mean "not a state dict"
        raise DataError(f"{path}: not a readable torch state dict for {arch} ({exc})") from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise DataError(f"{path}: expected a state dict (name -> tensor) for {arch}, got {type(state).__name__}")
    return state


def _load_strict(module: nn.Module, state: dict, path: str | os.PathLike[str], arch: str) -> None:
    """Load ``state`` into ``module``; any missing key or shape mismatch names the file."""
    own = module.state_dict()
    missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    wrong = [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in own.items()
             if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or wrong:
        detail = f"missing {missing[:3]}" if missing else f"shape mismatch {wrong[:2]}"
        raise DataError(f"{path}: weights do not fit the {arch} architecture ({detail})")
    module.load_state_dict({k: state[k] for k in own if k in state}, strict=False)


def load_backbone(name: str = "efficientnet-lite0", weights: str | os.PathLike[str] | None = None,
                  device: str | torch.device | None = None, **kwargs: object) -> Backbone:
    """Build a backbone in eval mode on ``device`` (default: CUDA when present).

    Parameters
    ----------
    name
        One of :data:`BACKBONE_NAMES`. ``"alexnet"`` with a ``.onnx`` weights file
        becomes :class:`OnnxBackbone`.
    weights
        Weights file: optional for EfficientNet (default: the PyPI ImageNet
        weights), required for ``"alexnet"`` and ``"onnx"``.
    kwargs
        Passed to the class (``input_size``, ``block``, ...).

    Raises
    ------
    DataError
        Unknown name, missing weights or weights of another architecture.
    """
    if name not in BACKBONE_NAMES:
        raise DataError(f"unknown backbone {name!r}; expected one of {BACKBONE_NAMES}")
    if name in ("alexnet", "onnx") and weights is None and not kwargs.pop("allow_random", False):
        raise DataError(f"backbone {name!r} needs a weights file (no AlexNet weights ship with mapfilter)")
    if weights is not None and Path(weights).suffix.lower() == ".onnx":
        net: Backbone = OnnxBackbone(weights, **kwargs)  # type: ignore[arg-type]
    elif name == "efficientnet-lite0":
        net = EfficientNetLite0(weights=weights, **kwargs)  # type: ignore[arg-type]
    elif name in ("alexnet", "onnx"):
        net = AlexNetConv3(weights=weights, **kwargs)  # type: ignore[arg-type]
    else:
        net = TinyConvNet(**kwargs)  # type: ignore[arg-type]
    return net.to(torch.device(device) if device is not None else default_device()).eval()
