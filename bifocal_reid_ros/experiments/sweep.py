"""(1) Resolution sweep, the method's Fig. 8 protocol, on every re-id data set present.

LOMO+XQDA and GOG+XQDA; 10 random identity splits (single shot, gallery camera 1, probe
camera 2; a data set with a fixed split, Market-1501, gives its one split) drawn once and
used at every level; probe and gallery down-sampled to 100/95/90/75/50/25 % and brought back
to the model's input size (``evaluation.degrade``); XQDA trained at full resolution. This is
``bifocal_eval --sweep`` restricted to the two methods, per data set.
"""
from __future__ import annotations

from pathlib import Path

from ..reid.datasets import ReidDataset, detect_layout, load_dataset
from ..reid.evaluation import SWEEP_LEVELS, evaluate, fixed_trial, parse_methods, random_trials
from ..reid.features import make_extractor

SWEEP_METHODS = ("lomo+xqda", "gog+xqda")
SWEEP_SPLITS = 10


def present_datasets(root) -> tuple[list[Path], list[Path]]:
    """Split the folders under ``root`` into data sets whose layout a reader detects and the rest.

    Returns (readable folders, unreadable folders); both empty when ``root`` is absent.
    """
    root = Path(root)
    if not root.is_dir():
        return [], []
    readable, unreadable = [], []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        try:
            detect_layout(folder)
            readable.append(folder)
        except ValueError:
            unreadable.append(folder)
    return readable, unreadable


def level_key(level: float) -> str:
    """JSON key of a resolution level: ``"100"``, ``"95"``, ..."""
    return f"{level:g}"


def relative_drop(rank1: dict, level: float) -> float:
    """Relative rank-1 drop [%] from 100 % resolution to ``level``: 100 (r100 - r) / r100."""
    full = rank1[level_key(100)]
    return float("nan") if full == 0 else 100.0 * (full - rank1[level_key(level)]) / full


def run_sweep(dataset: ReidDataset, splits: int = SWEEP_SPLITS, seed: int = 0, methods=SWEEP_METHODS,
              extractors: dict | None = None, levels=SWEEP_LEVELS, progress=None) -> dict:
    """Rank-1 per method and level over the same splits at every level.

    ``extractors`` (feature name -> extractor) defaults to the features' default settings.
    Returns ``{"rank1": {method: {level: mean}}, "rank1_std": ..., "mAP": ...,
    "relative_drop": {method: {"100_to_50": %, "100_to_25": %}}, "splits": [test person ids
    per split], ...}``.
    """
    features = sorted({feature for _, feature, _ in parse_methods(methods)})
    extractors = extractors or {feature: make_extractor(feature) for feature in features}
    trials = ([fixed_trial(dataset)] if dataset.subsets is not None else
              random_trials(dataset.person_ids, dataset.camera_ids, splits, seed))
    result = evaluate(dataset, methods, trials, extractors, levels, progress=progress)
    sweep = result["sweep"]
    rank1 = {m: {level: scores["rank1"]["mean"] for level, scores in per_level.items()}
             for m, per_level in sweep.items()}
    drops = {m: {f"100_to_{level_key(level)}": relative_drop(r, level) for level in (50, 25)
                 if level_key(level) in r} for m, r in rank1.items()}
    return {"dataset": dataset.name, "layout": dataset.layout, "images": len(dataset),
            "splits": [sorted(set(dataset.person_ids[t.probe].tolist())) for t in trials],
            "levels": [level_key(level) for level in levels], "rank1": rank1,
            "rank1_std": {m: {level: s["rank1"]["std"] for level, s in per_level.items()}
                          for m, per_level in sweep.items()},
            "mAP": {m: {level: s["mAP"]["mean"] for level, s in per_level.items()} for m, per_level in sweep.items()},
            "relative_drop": drops, "feature_seconds": result["feature_seconds"]}


def sweep_datasets(root, splits: int = SWEEP_SPLITS, seed: int = 0, methods=SWEEP_METHODS, progress=None) -> dict:
    """Run ``run_sweep`` on every readable data set under ``root``.

    Returns ``{"datasets": {name: result}, "unreadable": [folder names no reader takes]}``.
    """
    readable, unreadable = present_datasets(root)
    out = {folder.name: run_sweep(load_dataset(folder), splits, seed, methods, progress=progress)
           for folder in readable}
    return {"datasets": out, "unreadable": [folder.name for folder in unreadable]}
