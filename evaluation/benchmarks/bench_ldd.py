"""Benchmark: LDD-25 descriptor time per image, matching time per pair, the whole Corridor evaluation.

The descriptor is timed twice on the same images (interleaved, best of
``--repeats`` per image): all crops of an image in one
backbone batch (what :class:`~observation_models.images.ldd.LDDExtractor` does) and a
naive loop pushing one crop at a time; the target is a speed-up of at least 2×.
Proposals (Edge Boxes) are timed separately because both paths share them.
No cache is used. Numbers go to stdout and, with ``--json``, to a file.

Usage::

    python -m evaluation.benchmarks.bench_ldd ../shared/data/vpr/vprbench_corridor [--images 20] [--full] [--json OUT]
"""

from __future__ import annotations

import time

import numpy as np
import torch

from evaluation.arguments import CommandParser, existing_dir, non_negative_int, output_file, positive_int, text
from evaluation.exits import script
from evaluation.ldd.place_recognition import load_pair_dataset
from evaluation.outputs import OutputPlan
from maps.atomic import write_json
from observation_models.images.backbones import load_backbone
from observation_models.images.ldd import LDDConfig, LDDExtractor
from observation_models.images.proposals import read_image
from observation_models.ldd_matching import PackedDescriptors, similarity_matrix

TARGET_SPEEDUP = 2.0


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


@script("python -m evaluation.benchmarks.bench_ldd")
def main(argv: list[str] | None = None) -> int:
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", type=existing_dir,
                   help="query/ref dataset folder (e.g. ../shared/data/vpr/vprbench_corridor)")
    p.add_argument("--images", type=positive_int, default=20, help="images timed per descriptor variant (default 20)")
    p.add_argument("--repeats", type=positive_int, default=3, help="best of this many runs (default 3)")
    p.add_argument("--full", action="store_true", help="also time the whole evaluation (LDD-25, no cache)")
    p.add_argument("--device", type=text, help="torch device (default: cuda when present)")
    p.add_argument("--threads", type=non_negative_int, help="torch CPU threads (default: torch's choice; 1 is steadier "
                   "on a busy machine)")
    p.add_argument("--json", type=output_file, help="write the timings here")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        if args.threads:
            torch.set_num_threads(args.threads)
        data = load_pair_dataset(args.dataset)
        images = [read_image(path) for path in data.queries[: args.images]]
        extractor = LDDExtractor(load_backbone(device=args.device), LDDConfig())
        extractor.describe(images[0])  # warm-up: weights, numba, allocator
        extractor.describe(images[0], batched=False)
        n = len(images)
        # batched and naive are interleaved image by image so that both see the same machine load
        t_props, t_batched, t_naive = (np.full(n, np.inf) for _ in range(3))
        for _ in range(args.repeats):
            for i, im in enumerate(images):
                t_props[i] = min(t_props[i], _best_of(lambda: extractor.proposer.propose(im), 1))
                t_batched[i] = min(t_batched[i], _best_of(lambda: extractor.describe(im), 1))
                t_naive[i] = min(t_naive[i], _best_of(lambda: extractor.describe(im, batched=False), 1))
        t_props, t_batched, t_naive = float(t_props.mean()), float(t_batched.mean()), float(t_naive.mean())
        descs = [extractor.describe(im) for im in images]
        packed = PackedDescriptors.pack((descs * (100 // n + 1))[:100])  # 100 x 100 pairs: per-call overhead amortised
        similarity_matrix(packed, packed)  # warm-up (numba)
        t_match = _best_of(lambda: similarity_matrix(packed, packed), args.repeats) / 100 ** 2
        out = {"dataset": data.name, "images": n, "device": str(extractor.encoder.backbone.device),
               "torch_threads": torch.get_num_threads(),
               "crops_per_image": float(np.mean([sum(d.counts) for d in descs])),
               "proposals_s_per_image": t_props, "descriptor_batched_s_per_image": t_batched,
               "descriptor_naive_s_per_image": t_naive,
               "cnn_speedup_batched_vs_naive": (t_naive - t_props) / max(t_batched - t_props, 1e-9),
               "descriptor_speedup_batched_vs_naive": t_naive / t_batched, "matching_s_per_pair": t_match}
        print(f"{data.name}: {n} images, {out['crops_per_image']:.0f} crops per image, device {out['device']}, "
              f"{out['torch_threads']} torch threads")
        print(f"  proposals (Edge Boxes)       {1e3 * t_props:8.1f} ms / image")
        print(f"  LDD-25 descriptor, batched   {1e3 * t_batched:8.1f} ms / image")
        print(f"  LDD-25 descriptor, per crop  {1e3 * t_naive:8.1f} ms / image")
        print(f"  speed-up: {out['descriptor_speedup_batched_vs_naive']:.2f}x whole descriptor, "
              f"{out['cnn_speedup_batched_vs_naive']:.2f}x CNN part (target >= {TARGET_SPEEDUP:g}x)")
        print(f"  matching                     {1e6 * t_match:8.1f} us / pair")
        if args.full:
            t = time.perf_counter()
            ex = LDDExtractor(load_backbone(device=args.device), LDDConfig())
            q = [ex.describe(read_image(path)) for path in data.queries]
            r = [ex.describe(read_image(path)) for path in data.refs]
            sim = similarity_matrix(q, r)
            out["full_evaluation_s"] = time.perf_counter() - t
            out["full_evaluation_pairs"] = int(sim.size)
            print(f"  whole {data.name} LDD-25 evaluation ({len(q)}x{len(r)}): {out['full_evaluation_s']:.1f} s")
        if args.json:
            write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
