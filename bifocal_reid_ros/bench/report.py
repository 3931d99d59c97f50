"""docs/results/benchmarks.md from the benchmark JSON: targets first, then every number."""
from pathlib import Path


def _get(results, *keys):
    value = results
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def _targets(r) -> list[tuple[str, str, object, bool | None]]:
    """(issue target, what, measured, met?) rows; met is None when the section did not run."""
    rows = []

    def add(label, value, ok, unit=""):
        shown = "not run" if value is None else (f"{value:.3g}{unit}" if isinstance(value, float) else value)
        rows.append((label, shown, None if value is None else bool(ok(value))))

    for enc in ("rgb8", "mono8"):
        add(f"transport {enc} 1936x1216 @30 Hz with profile: rate >= 29.5 Hz",
            _get(r, "transport", "profile", enc, "rate_hz"), lambda v: v >= 29.5, " Hz")
        add(f"transport {enc} with profile: latency p50 <= 20 ms",
            _get(r, "transport", "profile", enc, "latency_p50_ms"), lambda v: v <= 20, " ms")
    add("dewarp_node defaults (dewarped 1280x960 rgb8, pair 968x608 mono8): all outputs of one pair <= 15 ms",
        _get(r, "dewarp", "node_ms"), lambda v: v <= 15, " ms")
    add("dewarp_node defaults: overhead over bare cv2.remap <= 10 %", _get(r, "dewarp", "overhead"),
        lambda v: v <= 0.10)
    add("dewarp_node, pair at the rectilinear's full scale (1936x1216): all outputs of one pair <= 15 ms",
        _get(r, "dewarp", "full_scale", "node_ms"), lambda v: v <= 15, " ms")
    add("disparity_node: overhead over bare StereoSGBM (mono8) <= 10 %",
        _get(r, "disparity_node", "overhead_mono8"), lambda v: v <= 0.10)
    add("SGM ROI mode, 3 people: >= 4x faster than full frame",
        _get(r, "sgm", "matcher", "roi_speedup"), lambda v: v >= 4, "x")
    noise = _get(r, "sgm", "depth_noise")
    add("depth spread vs sigma_Z of eq. (1): within 20 %",
        None if noise is None else max(n["relative_error"] for n in noise), lambda v: v <= 0.2)
    add("Tsukuba bad-1 (default parameters, invalid = bad) <= 4.0 %",
        _get(r, "stereo_accuracy", "tsukuba", "sgm", "bad1"), lambda v: v <= 4.0, " %")
    add("LOMO <= 10 ms per 128x48 crop (batched, wall)",
        _get(r, "features", "wall_ms_per_crop", "lomo"), lambda v: v <= 10, " ms")
    add("GOG (4 colour spaces fused) <= 30 ms per crop (batched, wall)",
        _get(r, "features", "wall_ms_per_crop", "gog"), lambda v: v <= 30, " ms")
    add("one probe vs 10 000 gallery samples <= 5 ms",
        _get(r, "gallery", "dim64_n10000", "match_ms"), lambda v: v <= 5, " ms")
    for section in ("graph", "graph_groundtruth"):
        for mode in ("processes", "composed"):
            where = f"whole graph from a bag, 1936x1216, 3 people, detector {_get(r, section, 'detector')}, {mode}"
            add(f"{where}: >= 10 identities/s at 10 Hz input",
                _get(r, section, "modes", mode, "10_hz", "identities_hz"), lambda v: v >= 10 * 0.98, " Hz")
            add(f"{where}: frame-to-identities latency p50 <= 100 ms at 10 Hz",
                _get(r, section, "modes", mode, "10_hz", "latency_p50_ms"), lambda v: v <= 100, " ms")
            add(f"{where}: latency p95 <= 200 ms at 10 Hz",
                _get(r, section, "modes", mode, "10_hz", "latency_p95_ms"), lambda v: v <= 200, " ms")
            add(f"{where}: highest input rate without drops >= 10 Hz",
                _get(r, section, "highest_sustained_input_hz", mode), lambda v: v >= 10, " Hz")
    runs = {run["rate_hz"]: run for run in _get(r, "aravis", "runs") or []}
    add("two GigE Vision fake cameras 1936x1216 through camera_node at 10 Hz (free run): no pair lost",
        runs.get(10.0, {}).get("pairs_lost"), lambda v: v == 0)
    add("the same, software-triggered by camera_node: no pair lost",
        _get(r, "aravis", "software_trigger_10hz", "pairs_lost"), lambda v: v == 0)
    add("stereo detector (the rig's default backend, the sequence detector detector_node runs), "
        "per full-resolution pair <= 60 ms (wall, mean over consecutive frames)",
        _get(r, "detector", "stereo", "sequence", "wall_mean_ms"), lambda v: v <= 60, " ms")
    # A video gets the sequence detector: its mean per frame is the cost; the worst frame is shown beside it.
    for stat, what in (("mean", "mean"), ("max", "worst frame")):
        add(f"monocular appearance detector, 768x576 vtest.avi (sequence detector, {what}, 2 threads): "
            "<= 150 ms per frame (wall)",
            _get(r, "monocular_detector", "appearance_sequence", f"wall_ms_{stat}"), lambda v: v <= 150, " ms")
    add("render one full-resolution pair well under 1 s", _get(r, "render", "median_ms"), lambda v: v < 500, " ms")
    return rows


def _flatten(value, prefix=""):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _flatten(item, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(value, list) and value and isinstance(value[0], dict):
        for i, item in enumerate(value):
            yield from _flatten(item, f"{prefix}[{i}]")
    else:
        yield prefix, value


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def write_markdown(results: dict, path: Path) -> None:
    """Write the benchmark ``results`` as a markdown report to ``path``."""
    m = results.get("machine", {})
    lines = ["# Benchmarks", "",
             f"`make bench` on {m.get('date')}: {m.get('cpu')}, {m.get('cores')} cores, Python {m.get('python')}, "
             f"load average {m.get('load_avg_at_start', 0):.1f} at start. Medians of several runs; each "
             "baseline measured in the same run.", "",
             "## Targets", "", "| target | measured | met |", "|---|---|---|"]
    for label, shown, ok in _targets(results):
        lines.append(f"| {label} | {shown} | {'-' if ok is None else ('yes' if ok else '**no**')} |")
    for section, value in results.items():
        if section == "machine":
            continue
        lines += ["", f"## {section}", "", "| key | value |", "|---|---|"]
        lines += [f"| {key} | {_format(item)} |" for key, item in _flatten(value)]
    path.write_text("\n".join(lines) + "\n")
