"""CNN junction and gap classifiers turning four directional images into a (soft) BSD.

The seed's BSD comes from two binary classifiers: *junction ahead* from the
front and back views, *gap between buildings* from the left and right views.
Here both heads sit on one shared :mod:`~observation_models.images.backbones`
backbone, whose last ``fine_tune`` stages are trained with the heads.

Data layout
-----------
A training folder holds any of

* ``junctions/``, ``non_junctions/``, ``gaps/``, ``non_gaps/``: images of each
  class (the layout of the published bsd-cnn-network);
* ``labels.csv`` with columns ``location_id, view, label`` (and optionally
  ``path``, relative to the folder; default ``images/<location_id>_<view>.<ext>``),
  ``view`` one of front/right/back/left, ``label`` 0/1. Front/back rows train
  the junction head, right/left rows the gap head.

Images to predict are named ``<location_id>_<view>.<ext>``.

Probabilities are calibrated by temperature scaling on the validation split,
and :class:`observation_models.SoftBSDModel` turns them into a likelihood over map states.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from maps.atomic import atomic_path, destination
from maps.errors import DataError
from maps.location_graph import N_BSD_BITS
from observation_models.images.backbones import Backbone, default_device, load_backbone
from observation_models.images.proposals import read_image

VIEWS: tuple[str, ...] = ("front", "right", "back", "left")  # BSD bit order
TASKS: tuple[str, ...] = ("junction", "gap")
TASK_OF_VIEW = {"front": 0, "back": 0, "right": 1, "left": 1}
CLASS_FOLDERS = {"junctions": (0, 1), "non_junctions": (0, 0), "gaps": (1, 1), "non_gaps": (1, 0)}
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".tif", ".tiff")
CHECKPOINT_FORMAT = "mapfilter-bsd-cnn/1"


@dataclass(frozen=True)
class BSDSample:
    """One labelled image: ``task`` 0 = junction, 1 = gap."""

    path: Path
    task: int
    label: int
    location: str = ""
    view: str = ""


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def load_bsd_dataset(root: str | os.PathLike[str]) -> list[BSDSample]:
    """Labelled samples of a training folder (see the module docstring).

    Raises
    ------
    DataError
        Missing folder, no sample, a bad CSV row or a missing image.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: BSD training folder not found")
    samples: list[BSDSample] = []
    for folder, (task, label) in CLASS_FOLDERS.items():
        if (root / folder).is_dir():
            samples += [BSDSample(p, task, label, p.stem, "") for p in _images_in(root / folder)]
    csv_path = root / "labels.csv"
    if csv_path.is_file():
        with open(csv_path, newline="") as fh:
            for line, row in enumerate(csv.DictReader(fh), start=2):
                try:
                    loc, view, label = row["location_id"].strip(), row["view"].strip().lower(), int(row["label"])
                except (KeyError, ValueError, AttributeError) as exc:
                    raise DataError(f"{csv_path}:{line}: expected location_id, view, label (0/1); got {row}") from exc
                if view not in TASK_OF_VIEW or label not in (0, 1):
                    raise DataError(f"{csv_path}:{line}: view must be one of {VIEWS} and label 0/1, got {view!r}, "
                                    f"{label}")
                path = root / row["path"] if row.get("path") else _find_view_image(root / "images", loc, view)
                if path is None or not path.is_file():
                    raise DataError(f"{csv_path}:{line}: image for location {loc!r} view {view!r} not found "
                                    f"({path or root / 'images' / f'{loc}_{view}.*'})")
                samples.append(BSDSample(path, TASK_OF_VIEW[view], label, loc, view))
    if not samples:
        raise DataError(f"{root}: no training images (expected {', '.join(CLASS_FOLDERS)}/ or labels.csv)")
    return samples


def _find_view_image(folder: Path, location: str, view: str) -> Path | None:
    for suffix in IMAGE_SUFFIXES:
        p = folder / f"{location}_{view}{suffix}"
        if p.is_file():
            return p
    return None


class BSDNet(nn.Module):
    """Shared backbone + two logistic heads (junction, gap) on the pooled features.

    Attributes
    ----------
    temperature
        (2,) calibration temperatures per head (1 = uncalibrated).
    """

    def __init__(self, backbone: Backbone, dropout: float = 0.2) -> None:
        super().__init__()
        self.backbone = backbone
        self.heads = nn.Sequential(nn.Dropout(dropout), nn.Linear(backbone.channels, 2))
        self.register_buffer("temperature", torch.ones(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 2) logits [junction, gap]."""
        _, pooled = self.backbone(x)
        return self.heads(pooled)

    @torch.inference_mode()
    def predict_proba(self, images: Sequence[np.ndarray], batch_size: int = 32) -> np.ndarray:
        """(B, 2) calibrated probabilities [p(junction), p(gap)] of BGR images."""
        self.eval()
        out = []
        for i in range(0, len(images), batch_size):
            x = self.backbone.preprocess(images[i:i + batch_size])
            out.append(torch.sigmoid(self(x) / self.temperature).cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, 2))


def _trainable(net: BSDNet, fine_tune: int) -> list[nn.Parameter]:
    """Freeze the backbone except its last ``fine_tune`` stages; return the parameters to train."""
    bb = net.backbone
    stages: list[nn.Module] = list(getattr(bb, "blocks", getattr(bb, "features", [])))
    for p in bb.parameters():
        p.requires_grad_(False)
    for stage in stages[len(stages) - fine_tune:] if fine_tune > 0 else []:
        for p in stage.parameters():
            p.requires_grad_(True)
    return [p for p in net.parameters() if p.requires_grad]


def augment(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random horizontal flip, crop (80–100 % of each side) and brightness/contrast jitter.

    A flip keeps both labels (a junction ahead or a gap at the side stays one).
    """
    h, w = image.shape[:2]
    if rng.random() < 0.5:
        image = image[:, ::-1]
    s = rng.uniform(0.8, 1.0)
    ch, cw = max(8, int(h * s)), max(8, int(w * s))
    y, x = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
    image = image[y:y + ch, x:x + cw].astype(np.float32)
    image = image * rng.uniform(0.75, 1.25) + rng.uniform(-25, 25)
    return np.clip(image, 0, 255).astype(np.uint8)


@dataclass
class TrainResult:
    """What :func:`train_bsd` returns: the best model, its validation metrics and the epoch log."""

    model: BSDNet
    metrics: dict
    history: list[dict]
    best_epoch: int


def _split(samples: Sequence[BSDSample], val_fraction: float, rng: np.random.Generator) -> tuple[list, list]:
    """Stratified split by (task, label), at least one validation sample per non-empty class."""
    train, val = [], []
    for task in (0, 1):
        for label in (0, 1):
            group = [s for s in samples if s.task == task and s.label == label]
            rng.shuffle(group)
            k = min(len(group) - 1, max(1, round(val_fraction * len(group)))) if len(group) > 1 else 0
            val += group[:k]
            train += group[k:]
    return train, val


def _batch_loss(net: BSDNet, images: Sequence[np.ndarray], tasks: np.ndarray, labels: np.ndarray) -> torch.Tensor:
    logits = net(net.backbone.preprocess(images))
    t = torch.as_tensor(tasks, device=logits.device)
    y = torch.as_tensor(labels, dtype=torch.float32, device=logits.device)
    chosen = logits.gather(1, t[:, None]).squeeze(1)  # only the head of the sample's task is supervised
    return nn.functional.binary_cross_entropy_with_logits(chosen, y)


def _logits(net: BSDNet, images: Sequence[np.ndarray], tasks: np.ndarray, batch: int = 64) -> np.ndarray:
    net.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            lg = net(net.backbone.preprocess(images[i:i + batch])).cpu().numpy()
            out.append(lg[np.arange(lg.shape[0]), tasks[i:i + batch]])
    return np.concatenate(out) if out else np.zeros(0)


def fit_logit_temperature(logits: np.ndarray, labels: np.ndarray) -> float:
    """Temperature minimising the negative log-likelihood of ``sigmoid(logits / T)`` (grid on log T)."""
    if len(logits) == 0 or len(np.unique(labels)) < 2:
        return 1.0
    grid = np.exp(np.linspace(np.log(0.05), np.log(20.0), 241))
    z = logits[None, :] / grid[:, None]
    y = labels[None, :].astype(np.float64)
    nll = (np.logaddexp(0, z) - y * z).mean(axis=1)
    return float(grid[np.argmin(nll)])


def classification_metrics(prob: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> dict:
    """TPR, TNR and accuracy (the seed's Table 6.1) of thresholded probabilities."""
    pred = prob >= threshold
    pos, neg = labels == 1, labels == 0
    return {"n": int(len(labels)), "n_positive": int(pos.sum()), "n_negative": int(neg.sum()),
            "tpr": float(pred[pos].mean()) if pos.any() else float("nan"),
            "tnr": float((~pred[neg]).mean()) if neg.any() else float("nan"),
            "accuracy": float((pred == pos).mean()) if len(labels) else float("nan")}


def evaluate_bsd(model: BSDNet, samples: Sequence[BSDSample], images: Sequence[np.ndarray] | None = None) -> dict:
    """Per-task metrics of ``model`` on ``samples``: ``{"junction": {...}, "gap": {...}}``."""
    images = [read_image(s.path) for s in samples] if images is None else images
    prob = model.predict_proba(images) if len(images) else np.zeros((0, 2))
    tasks = np.array([s.task for s in samples], dtype=np.int64)
    labels = np.array([s.label for s in samples], dtype=np.int64)
    out = {}
    for t, name in enumerate(TASKS):
        m = tasks == t
        out[name] = classification_metrics(prob[m, t] if m.any() else np.zeros(0), labels[m])
    return out


def save_checkpoint(net: BSDNet, path: str | os.PathLike[str], **extra: object) -> None:
    """Write the model atomically (state dict, backbone config, temperatures, extras)."""
    payload = {"format": CHECKPOINT_FORMAT, "backbone": net.backbone.config(),
               "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}, **extra}
    with atomic_path(path, suffix=".pt") as tmp:
        torch.save(payload, tmp)


def load_bsd_model(path: str | os.PathLike[str], device: str | torch.device | None = None) -> BSDNet:
    """Read a checkpoint written by :func:`train_bsd`.

    Raises
    ------
    DataError
        Missing file, or not a mapfilter BSD checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: BSD model file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch's text advises weights_only=False (running code from the file)
        raise DataError(f"{path}: not a model written by mapfilter train-bsd (not a readable checkpoint: "
                        f"{type(exc).__name__})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise DataError(f"{path}: not a mapfilter BSD checkpoint (expected format {CHECKPOINT_FORMAT})")
    cfg = dict(ckpt["backbone"])
    name = cfg.pop("name")
    cfg.pop("path", None)
    # the checkpoint holds every weight: build the architecture without loading ImageNet weights
    if name == "efficientnet-lite0":
        cfg["pretrained"] = False
    if name == "alexnet":
        cfg["allow_random"] = True
    if name == "onnx":
        raise DataError(f"{path}: ONNX backbones cannot be fine-tuned, so no checkpoint can use one")
    net = BSDNet(load_backbone(name, None, "cpu", **cfg))
    try:
        net.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise DataError(f"{path}: weights do not fit the {name} BSD network ({str(exc)[:200]})") from exc
    return net.to(torch.device(device) if device is not None else default_device()).eval()


def train_bsd(samples: Sequence[BSDSample], out: str | os.PathLike[str], backbone: Backbone | None = None,
              epochs: int = 30, batch_size: int = 16, lr: float = 1e-3, patience: int = 5,
              val_fraction: float = 0.2, fine_tune: int = 2, seed: int = 0, progress: bool = True) -> TrainResult:
    """Fine-tune the two heads (and the last ``fine_tune`` backbone stages) with early stopping.

    Each epoch trains on augmented images and measures the validation loss;
    whenever it improves the model is checkpointed to ``out`` (atomically).
    Training stops after ``patience`` epochs without improvement; the best
    model is reloaded, its temperatures fitted on the validation split, and
    the final checkpoint (with metrics) written to ``out``.

    Raises
    ------
    DataError
        Fewer than two samples, or an unreadable image.
    """
    if len(samples) < 2:
        raise DataError(f"need at least 2 labelled images to train, got {len(samples)}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    backbone = backbone if backbone is not None else load_backbone()
    net = BSDNet(backbone).to(backbone.device)
    train, val = _split(samples, val_fraction, rng)
    cache = {s.path: read_image(s.path) for s in samples}
    val_imgs = [cache[s.path] for s in val]
    val_t = np.array([s.task for s in val], dtype=np.int64)
    val_y = np.array([s.label for s in val], dtype=np.int64)
    opt = torch.optim.AdamW(_trainable(net, fine_tune), lr=lr, weight_decay=1e-4)
    best, best_epoch, bad, history = np.inf, -1, 0, []
    for epoch in tqdm(range(epochs), desc="train-bsd", disable=not progress, leave=False):
        net.train()
        net.backbone.eval()  # frozen BatchNorm statistics: small batches would spoil them
        order = rng.permutation(len(train))
        losses = []
        for i in range(0, len(order), batch_size):
            batch = [train[j] for j in order[i:i + batch_size]]
            imgs = [augment(cache[s.path], rng) for s in batch]
            loss = _batch_loss(net, imgs, np.array([s.task for s in batch]), np.array([s.label for s in batch]))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        if len(val):
            lg = _logits(net, val_imgs, val_t)
            val_loss = float((np.logaddexp(0, lg) - val_y * lg).mean())
        else:
            val_loss = float(np.mean(losses))
        history.append({"epoch": epoch, "train_loss": float(np.mean(losses)), "val_loss": val_loss})
        if val_loss < best - 1e-4:
            best, best_epoch, bad = val_loss, epoch, 0
            save_checkpoint(net, out, epoch=epoch, val_loss=val_loss)
        else:
            bad += 1
            if bad >= patience:
                break
    net = load_bsd_model(destination(out), backbone.device)  # the best checkpoint, wherever it is staged
    temps = [1.0, 1.0]
    if len(val):
        lg = _logits(net, val_imgs, val_t)
        temps = [fit_logit_temperature(lg[val_t == t], val_y[val_t == t]) for t in (0, 1)]
    net.temperature.copy_(torch.tensor(temps, dtype=torch.float32))
    metrics = evaluate_bsd(net, val, val_imgs) if len(val) else {}
    save_checkpoint(net, out, epoch=best_epoch, val_loss=best, metrics=metrics, history=history,
                    n_train=len(train), n_val=len(val))
    return TrainResult(net, metrics, history, best_epoch)


# ----------------------------------------------------------------- prediction
def find_view_images(folder: str | os.PathLike[str]) -> dict[str, dict[str, Path]]:
    """``{location_id: {view: path}}`` from files named ``<location_id>_<view>.<ext>``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: image folder not found")
    found: dict[str, dict[str, Path]] = {}
    for p in _images_in(folder):
        loc, _, view = p.stem.rpartition("_")
        if loc and view.lower() in VIEWS:
            found.setdefault(loc, {})[view.lower()] = p
    if not found:
        raise DataError(f"{folder}: no images named <location_id>_<view>.<ext> with view in {VIEWS}")
    return found


def predict_bsd(model: BSDNet, folder: str | os.PathLike[str], threshold: float = 0.5) -> list[dict]:
    """Per location: p(bit = 1) for the four BSD bits (NaN where a view is missing) and the hard bits."""
    views = find_view_images(folder)
    rows = []
    for loc in tqdm(sorted(views), desc="predict-bsd", leave=False, disable=None):
        present = [v for v in VIEWS if v in views[loc]]
        probs = model.predict_proba([read_image(views[loc][v]) for v in present])
        p = np.full(N_BSD_BITS, np.nan)
        for k, v in enumerate(present):
            p[VIEWS.index(v)] = probs[k, TASK_OF_VIEW[v]]
        rows.append({"location_id": loc, "p": p, "bits": np.where(np.isnan(p), -1, (p >= threshold).astype(int))})
    return rows
