"""``mapfilter ldd-eval``: LDD and the seed's baselines on query/reference image pairs (Table 3.1)."""

from __future__ import annotations

import argparse
from pathlib import Path

from evaluation.arguments import cache_dir, existing_dir, existing_file, output_figure, output_file, positive_int, text
from evaluation.ldd.place_recognition import (
    ALL_METHODS,
    DEFAULT_METHODS,
    run_ldd_eval,
    run_ldd_filter,
    table_3_1,
    write_outputs,
)
from evaluation.outputs import declare_cache, declare_file
from maps.errors import DataError

NAME = "ldd-eval"
HELP = ("Image place recognition on a query/ref dataset: precision at full recall and PR curves "
        "for LDD-25/50, CLM-25/50, CWI, dense SIFT and GIST.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter ldd-eval``."""
    p.add_argument("--dataset", type=existing_dir, required=True,
                   help="folder with query/, ref/ and optionally ground_truth.csv")
    p.add_argument("--json", type=output_file, required=True,
                   help="write the report here (similarity matrices go beside it)")
    p.add_argument("--plot", type=output_figure, help="write the precision-recall curves here (PNG)")
    p.add_argument("--methods", nargs="+", type=text, default=list(DEFAULT_METHODS), metavar="METHOD",
                   help=f"methods to run (default: all of {' '.join(DEFAULT_METHODS)}; also vLDD-25, vLDD-50)")
    p.add_argument("--backbone", default="efficientnet-lite0", choices=("efficientnet-lite0", "alexnet"),
                   help="CNN for LDD, CLM and CWI (alexnet needs --weights)")
    p.add_argument("--weights", type=existing_file,
                   help="backbone weights: torchvision AlexNet state dict (.pth) or ONNX (.onnx)")
    p.add_argument("--edge-model", type=existing_file,
                   help="OpenCV structured-edge model (model.yml.gz); default: gradient edges")
    p.add_argument("--cache", type=cache_dir, help="descriptor cache folder (default: ldd_cache/ beside --json)")
    p.add_argument("--filter-plot", type=output_figure,
                   help="also run the histogram filter with LDDModel along the query sequence "
                        "and plot top-1 against frames here (PNG); the numbers go into the JSON under 'filter'")
    p.add_argument("--filter-method", type=text, default="LDD-25",
                   help="descriptor for the filter run (default LDD-25)")
    p.add_argument("--filter-frames", type=positive_int, default=20,
                   help="longest route for the filter run (default 20)")
    p.add_argument("--ldd-rule", default="best-pair", choices=("best-pair", "greedy-mean"),
                   help="LDD section matching: best cosine pair per section (default, the seed's) or the mean of a "
                   "one-to-one matching of all landmarks")
    p.add_argument("--device", type=text, help="torch device (default: cuda when present, else cpu)")


def run(args: argparse.Namespace) -> int:
    """Run the evaluation, print the table and write the outputs."""
    bad = [m for m in args.methods if m not in ALL_METHODS]
    if bad:
        raise DataError(f"--methods: unknown {bad}; expected some of {' '.join(ALL_METHODS)}")
    if args.filter_plot and not args.filter_method.endswith(("LDD-25", "LDD-50")):
        raise DataError(f"--filter-method {args.filter_method!r}: expected an LDD variant (LDD-25, LDD-50, vLDD-25, "
                        "vLDD-50)")
    cache = Path(args.cache) if args.cache else Path(args.json).resolve().parent / "ldd_cache"
    declare_cache(cache, "--cache")
    stem = Path(args.json).with_suffix("")
    for derived in ("_similarity.npz", "_table.md", *(f"_similarity_{m}.png" for m in dict.fromkeys(args.methods))):
        declare_file(f"{stem}{derived}", "--json", figure=derived.endswith(".png"))
    report, sims = run_ldd_eval(args.dataset, args.methods, cache, args.backbone, args.weights, args.device,
                                args.edge_model, progress=lambda name: print(f"  {name} ...", flush=True),
                                ldd_rule=args.ldd_rule)
    print(f"{report['dataset']}: {report['n_queries']} queries, precision at 100 % recall")
    print(table_3_1(report))
    if args.filter_plot:
        if args.filter_frames < 1:
            raise DataError(f"--filter-frames {args.filter_frames}: expected a positive number of frames")
        from evaluation.ldd.sequence_filter import plot_filter

        res = run_ldd_filter(args.dataset, args.filter_method, args.filter_frames, cache, args.backbone,
                             args.weights, args.device, args.edge_model, args.ldd_rule)
        report["filter"] = res
        print(f"histogram filter + LDDModel ({res['method']}, T={res['temperature']:.3g}): top-1 "
              + ", ".join(f"{L} fr {100 * v:.1f} %" for L, v in zip(res["frames"], res["top1"])
                          if L in (1, 2, 5, 10, 20))
              + f"; single image {100 * res['single_image']:.1f} %")
        plot_filter(res, f"{report['dataset']}: {res['method']} in the histogram filter", args.filter_plot)
    for path in write_outputs(report, sims, args.json, args.plot):
        print(f"  wrote {path}")
    return 0
