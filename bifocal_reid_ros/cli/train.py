"""bifocal_train: learn an XQDA re-id model on a data set and write the model file.

``--feature onnx`` trains on the embeddings of the ONNX file ``--onnx-model``; the model file
keeps that file's hash, input size and normalisation (reid/onnx_embedding.py).
"""
from __future__ import annotations

import sys
import time

import numpy as np

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.cli.progress import progress_bar
from bifocal_reid_ros.reid.datasets import LAYOUTS, ReidDataset, load_dataset
from bifocal_reid_ros.reid.evaluation import FeatureCache, fixed_trial
from bifocal_reid_ros.reid.features import FEATURES, make_extractor
from bifocal_reid_ros.reid.model_file import ReidModel, save_model
from bifocal_reid_ros.reid.xqda import XqdaModel


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_train."""
    p = ArgumentParser(prog="bifocal_train", description=__doc__)
    p.add_argument("dataset", help="data set directory")
    p.add_argument("--feature", choices=FEATURES, required=True, help="feature extractor")
    p.add_argument("--onnx-model", help="ONNX embedding file (--feature onnx)")
    p.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    p.add_argument("--layout", choices=LAYOUTS, help="data set layout (default: detected)")
    p.add_argument("--seed", type=int, default=0, help="seed of the identity subset (with --ids)")
    p.add_argument("--ids", type=float, default=1.0, metavar="FRACTION",
                   help="fraction of the identities to train on (default: all)")
    p.add_argument("--max-dim", type=int, default=None, help="cap on the XQDA subspace dimension")
    p.add_argument("--progress", action="store_true", help="progress bar even when stderr is no terminal")
    return p


def training_indices(dataset: ReidDataset, fraction: float, seed: int) -> np.ndarray:
    """Images of a seeded ``fraction`` of the identities (of the train split if there is one)."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"ids: fraction must be in (0, 1], got {fraction!r}")
    if dataset.subsets is not None:
        candidates = fixed_trial(dataset).train
    else:
        candidates = np.flatnonzero(dataset.person_ids >= 0)  # negative ids are junk
    ids = np.unique(dataset.person_ids[candidates])
    chosen = np.random.default_rng(seed).permutation(ids)[:max(2, round(fraction * ids.size))]
    return candidates[np.isin(dataset.person_ids[candidates], chosen)]


def main(argv=None) -> int:
    """Run the bifocal_train command; return its exit code (0 on success, 1 on a bad data set or output)."""
    args = build_parser().parse_args(argv)
    start = time.perf_counter()
    try:
        dataset = load_dataset(args.dataset, args.layout)
        indices = training_indices(dataset, args.ids, args.seed)
        extractor = make_extractor(args.feature, **({"model": args.onnx_model or ""} if args.feature == "onnx" else {}))
        features = FeatureCache(dataset, extractor, progress_bar(args.progress)).get(indices)
        labels = dataset.person_ids[indices]
        metric = XqdaModel(max_dim=args.max_dim).fit(features, labels)
        training = {"dataset": dataset.name, "layout": dataset.layout,
                    "n_ids": int(np.unique(labels).size), "n_images": int(indices.size),
                    "seed": args.seed, "id_fraction": args.ids}
        save_model(args.output, ReidModel(extractor.name, extractor.settings, extractor.input_size,
                                          metric, training))
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{args.feature}+xqda: {training['n_ids']} ids, {training['n_images']} images, "
          f"{metric.dim} -> {metric.subspace_dim} dims, {time.perf_counter() - start:.1f} s -> {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
