"""``mapfilter train-bsd``: fine-tune the junction and gap classifiers on labelled images."""

from __future__ import annotations

import argparse
from pathlib import Path

from evaluation.arguments import (
    existing_dir,
    existing_file,
    non_negative_int,
    open_probability,
    output_file,
    positive_float,
    positive_int,
    seed,
    text,
)
from maps.atomic import write_json
from maps.errors import DataError

NAME = "train-bsd"
HELP = "Train the CNN junction/gap classifiers (shared backbone) that turn four views into a BSD."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter train-bsd``."""
    p.add_argument("--data", type=existing_dir, required=True,
                   help="folder with junctions/ non_junctions/ gaps/ non_gaps/ and/or labels.csv")
    p.add_argument("--out", type=output_file, required=True,
                   help="model checkpoint to write (MODEL.pt, written atomically)")
    p.add_argument("--backbone", default="efficientnet-lite0", choices=("efficientnet-lite0", "alexnet", "tiny"),
                   help="feature extractor (alexnet needs --weights; tiny is random, for smoke tests)")
    p.add_argument("--weights", type=existing_file,
                   help="backbone weights file (torchvision AlexNet .pth; EfficientNet: default PyPI)")
    p.add_argument("--input-size", type=positive_int, help="side images are resized to (default: the backbone's)")
    p.add_argument("--epochs", type=positive_int, default=30, help="maximum epochs (default 30)")
    p.add_argument("--batch-size", type=positive_int, default=16)
    p.add_argument("--lr", type=positive_float, default=1e-3, help="AdamW learning rate (default 1e-3)")
    p.add_argument("--patience", type=positive_int, default=5,
                   help="early stopping: epochs without improvement (default 5)")
    p.add_argument("--val-fraction", type=open_probability, default=0.2,
                   help="validation share per class (default 0.2)")
    p.add_argument("--fine-tune", type=non_negative_int, default=2,
                   help="last backbone stages trained with the heads (default 2)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--device", type=text, help="torch device (default: cuda when present, else cpu)")
    p.add_argument("--json", type=output_file, help="write the validation metrics and training log here")


def run(args: argparse.Namespace) -> int:
    """Train, print TPR/TNR/accuracy per classifier (Table 6.1 layout)."""
    from observation_models.images.backbones import load_backbone
    from observation_models.images.bsd_cnn import TASKS, load_bsd_dataset, train_bsd  # torch: when it runs

    if args.epochs < 1 or args.batch_size < 1 or args.patience < 1 or not 0 < args.val_fraction < 1:
        raise DataError("--epochs, --batch-size and --patience must be positive and --val-fraction in (0, 1)")
    samples = load_bsd_dataset(args.data)
    kwargs = {} if args.input_size is None else {"input_size": args.input_size}
    backbone = load_backbone(args.backbone, args.weights, args.device, **kwargs)
    if backbone.name == "onnx":
        raise DataError(f"{args.weights}: an ONNX backbone cannot be fine-tuned; give a torch state dict")
    res = train_bsd(samples, args.out, backbone, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                    patience=args.patience, val_fraction=args.val_fraction, fine_tune=args.fine_tune, seed=args.seed)
    print(f"trained on {len(samples)} images; best epoch {res.best_epoch + 1} of {len(res.history)}; wrote {args.out}")
    print("| Classifier | TPR | TNR | Accuracy | n (val) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for task in TASKS:
        m = res.metrics.get(task)
        if m and m["n"]:
            print(f"| {task} | {100 * m['tpr']:.1f} | {100 * m['tnr']:.1f} | {100 * m['accuracy']:.1f} | {m['n']} |")
    if args.json:
        write_json(args.json, {"model": str(Path(args.out)), "metrics": res.metrics, "history": res.history,
                               "best_epoch": res.best_epoch, "temperature": res.model.temperature.tolist()})
    return 0
