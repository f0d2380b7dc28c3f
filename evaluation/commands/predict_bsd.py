"""``mapfilter predict-bsd``: BSD bits (and their probabilities) from four directional images per location."""

from __future__ import annotations

import argparse
import csv

import numpy as np

from evaluation.arguments import existing_dir, existing_file, open_probability, output_file, text
from maps.atomic import atomic_open
from maps.errors import DataError
from maps.location_graph import BSD_BIT_NAMES

NAME = "predict-bsd"
HELP = "Predict each location's BSD from images named <location>_<view>.<ext> (view: front/right/back/left)."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter predict-bsd``."""
    p.add_argument("--model", type=existing_file, required=True, help="checkpoint written by train-bsd")
    p.add_argument("--images", type=existing_dir, required=True, help="folder of <location>_<view>.<ext> images")
    p.add_argument("--out", type=output_file, required=True,
                   help="CSV: location_id, the 4 bits (-1 = view missing), 4 probabilities")
    p.add_argument("--threshold", type=open_probability, default=0.5,
                   help="probability above which a bit is 1 (default 0.5)")
    p.add_argument("--device", type=text, help="torch device (default: cuda when present, else cpu)")


def run(args: argparse.Namespace) -> int:
    """Predict and write the CSV atomically."""
    from observation_models.images.bsd_cnn import load_bsd_model, predict_bsd  # torch: only when the command runs
    if not 0.0 < args.threshold < 1.0:
        raise DataError(f"--threshold {args.threshold}: expected a probability in (0, 1)")
    model = load_bsd_model(args.model, args.device)
    rows = predict_bsd(model, args.images, args.threshold)
    with atomic_open(args.out, "w") as fh:
        w = csv.writer(fh)
        w.writerow(["location_id", *BSD_BIT_NAMES, *(f"p_{n}" for n in BSD_BIT_NAMES)])
        for r in rows:
            w.writerow([r["location_id"], *map(int, r["bits"]),
                        *("" if np.isnan(p) else f"{p:.4f}" for p in r["p"])])
    print(f"wrote {len(rows)} locations to {args.out}")
    return 0
