"""Soak: the whole graph for a long time, sampled for memory, latency, fds and /dev/shm.

``python -m bifocal_reid_ros.reliability.soak --minutes 30 [--source bag|sim] [--bag DIR]
[--graph config/graph.yaml] [--every 10]``

Runs the graph file fed by a replayed bag (default): camera_node's scenario is rendered
into a bag once (``bifocal_sim bag``, or ``--bag`` gives one) and ``bifocal_bag play --loop
--restamp`` replays it in camera_node's place at camera_node's frame rate, each pass with
later stamps. ``--source sim`` keeps camera_node rendering the looping scenario live.
Every ``--every`` s it samples each process's RSS and open file descriptors, the Fast DDS
segments in /dev/shm and the latency of ``persons/identities`` (its arrival minus the
arrival of ``rectilinear/camera_info`` with the same stamp, the frame's input).
Memory is judged after a warm-up (the longest of 60 s, 10 % of the run and one loop of the
simulated scenario: allocator arenas, caches and DDS pools grow until every input size, e.g.
the crops and stereo ROIs of a person walking near and far, has been seen) on the median RSS
of the first and of the last quarter of the remaining samples: a single sample may catch a frame in flight (a 7 MB image
and its copies, freed right after), which a median ignores and a leak does not escape.
Fails (exit 1) when a node's or the graph's RSS grows more than 5 % so, when the latency of
the last quarter exceeds the first quarter's by more than 20 % + 50 ms, when a node's fd
count grows, or when the graph leaves Fast DDS entries in /dev/shm (new since the start and
held by no live process once it stopped; port segments of other ROS domains, i.e. other
users of the machine, are not counted).
Writes docs/results/reliability/soak.{md,json} (``soak_sim`` for the simulator source).
"""
import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from bifocal_reid_ros.bags.scenario_bag import write_scenario_bag
from bifocal_reid_ros.bags.storage import BagError
from bifocal_reid_ros.capture.pair_source import simulated_scenario
from bifocal_reid_ros.graph import GraphRunner, NodeSpec, exit_reason, load_graph
from bifocal_reid_ros.reliability.common import (DEFAULT_GRAPH, RESULTS, SIMULATED_WALK, graph_env, use_gallery,
                                                 work_dir, write_results)
from bifocal_reid_ros.reliability.procstats import growth, sample, shm_domain, shm_in_use, shm_segments
from bifocal_reid_ros.sim.scenario import load_scenario

MEMORY_LIMIT = 0.05
LATENCY_FACTOR, LATENCY_SLACK_S = 1.2, 0.05
FD_SLACK = 2  # DDS may open a socket for a late-discovered peer
CAMERA_RATE_HZ = 10.0  # camera_node's rate_hz default


def simulated_camera(nodes) -> NodeSpec | None:
    """Return the camera_node entry of ``nodes`` that renders a scenario, or None."""
    return next((s for s in nodes if s.executable == "camera_node" and s.params.get("sim.scenario")), None)


def scenario_loop_s(nodes) -> float:
    """Seconds camera_node takes to render its scenario once (0 without a simulated camera)."""
    camera = simulated_camera(nodes)
    if camera is None:
        return 0.0
    frames = len(load_scenario(camera.params["sim.scenario"]).times())
    return frames / float(camera.params.get("rate_hz", CAMERA_RATE_HZ))


def replay_instead_of_camera(nodes, work: Path, bag: Path | None) -> tuple[list, Path | None]:
    """Return the nodes with camera_node replaced by a player of its scenario's bag.

    The nodes with camera_node replaced by a looping, restamped player of its scenario's
    bag (rendered into ``work`` unless ``bag`` is given), and the rendered bag to delete.
    """
    camera = simulated_camera(nodes)
    if camera is None:
        raise SystemExit("soak --source bag: the graph has no camera_node with sim.scenario to render")
    scenario = camera.params["sim.scenario"]
    rendered = None
    if bag is None:
        bag = rendered = work / "scenario_bag"
        print(f"soak: rendering {scenario} into {bag} ...", flush=True)
        try:
            rendered_scenario = simulated_scenario(scenario, camera.params.get("sim.dataset"))
            write_scenario_bag(rendered_scenario, bag, rendered_scenario.rig, start_ns=time.time_ns(),
                               advertised_rig=rendered_scenario.advertised_rig)
        except (ValueError, OSError, BagError) as err:  # ScenarioError is a ValueError
            raise SystemExit(f"soak: cannot render the scenario bag: {err}") from None
    # camera_node's frame rate: the scenario's frames, one per 1/rate_hz of wall time.
    rate = float(camera.params.get("rate_hz", CAMERA_RATE_HZ)) / load_scenario(scenario).rate_hz
    player = NodeSpec("bifocal_bag", name="bag_player",
                      arguments=["play", bag, "--loop", "--restamp", "--rate", f"{rate:g}"])
    return [player] + [s for s in nodes if s is not camera], rendered


def input_latencies(inputs: list[tuple], outputs: list[tuple], t0: float) -> list[tuple]:
    """Return the latency of each output record after its input.

    [(t, latency)] of each output record (arrival, stamp, size): its arrival minus the
    arrival of the input record with the same stamp (outputs without one are skipped).
    """
    arrived = {stamp: arrival for arrival, stamp, _ in inputs}
    return [(a - t0, a - arrived[s]) for a, s, _ in outputs if s in arrived]


def _median_rss(samples: list[dict], name: str) -> float:
    return float(np.median([s["nodes"][name]["rss_kib"] for s in samples if name in s["nodes"]]))


def judge(samples: list[dict], latencies: list[tuple], warmup_s: float, shm_left: list[str]) -> dict:
    """Judge a soak run.

    Checks of a soak from its samples [{t, nodes: {name: {rss_kib, fds}}}], latencies [(t, s)]
    and the Fast DDS entries the graph left in /dev/shm.
    """
    steady = [s for s in samples if s["t"] >= warmup_s] or samples[-1:]
    window = max(1, len(steady) // 4)
    head, tail = steady[:window], steady[-window:]
    names = sorted(n for n in head[0]["nodes"] if any(n in s["nodes"] for s in tail))
    per_node = {}
    for n in names:
        start, end = _median_rss(head, n), _median_rss(tail, n)
        per_node[n] = {"rss_kib_start": start, "rss_kib_end": end, "rss_growth": round(growth(start, end), 4),
                       "rss_kib_peak": max(s["nodes"][n]["rss_kib"] for s in steady if n in s["nodes"]),
                       "fds_start": head[0]["nodes"][n]["fds"], "fds_end": tail[-1]["nodes"][n]["fds"]}
    total = [float(np.median([sum(s["nodes"][n]["rss_kib"] for n in names if n in s["nodes"]) for s in part]))
             for part in (head, tail)]
    lat = [l for t, l in latencies if t >= warmup_s]
    quarter = max(1, len(lat) // 4)
    lat_first = float(np.median(lat[:quarter])) if lat else None
    lat_last = float(np.median(lat[-quarter:])) if lat else None
    failures = []
    for n, row in per_node.items():
        if row["rss_growth"] > MEMORY_LIMIT:
            failures.append(f"{n}: RSS grew {100 * row['rss_growth']:.1f} %")
        if row["fds_end"] > row["fds_start"] + FD_SLACK:
            failures.append(f"{n}: open fds {row['fds_start']} -> {row['fds_end']}")
    if growth(*total) > MEMORY_LIMIT:
        failures.append(f"graph RSS grew {100 * growth(*total):.1f} %")
    if not lat:
        failures.append("no persons/identities after the warm-up")
    elif lat_last > LATENCY_FACTOR * lat_first + LATENCY_SLACK_S:
        failures.append(f"latency rose from {lat_first:.3f} s to {lat_last:.3f} s")
    if shm_left:
        failures.append(f"{len(shm_left)} Fast DDS entries left in /dev/shm: {', '.join(shm_left[:5])}")
    return {"nodes": per_node, "graph_rss_kib": total, "graph_rss_growth": round(growth(*total), 4),
            "rss_window_samples": window, "latency_first_quarter_s": lat_first, "latency_last_quarter_s": lat_last,
            "latency_p95_s": float(np.percentile(lat, 95)) if lat else None, "identities_after_warmup": len(lat),
            "shm_left": shm_left, "failures": failures}


def markdown(args, verdict, samples, shm_during, shm_counts) -> str:
    """Return the soak results as a markdown report."""
    source = ("fed by its scenario's bag, replayed in a loop with new stamps each pass" if args.source == "bag"
              else "camera_node rendering its scenario live")
    lines = ["# Soak", "", f"`python -m bifocal_reid_ros.reliability.soak --minutes {args.minutes:g} --source "
             f"{args.source}` on `{args.graph.name}` ({source}; this machine: 2 cores); "
             f"samples every {args.every:g} s. "
             f"Memory after {verdict['warmup_s']:.0f} s of warm-up: start / end are the median RSS of the first / "
             f"last {verdict['rss_window_samples']} samples after it (peak: the largest single sample).", "",
             f"**{'PASS' if not verdict['failures'] else 'FAIL'}**" +
             ("" if not verdict["failures"] else ": " + "; ".join(verdict["failures"])), "",
             "| node | RSS start [MiB] | RSS end [MiB] | growth | peak [MiB] | fds start | fds end |",
             "|---|---|---|---|---|---|---|"]
    for n, r in verdict["nodes"].items():
        lines.append(f"| {n} | {r['rss_kib_start'] / 1024:.1f} | {r['rss_kib_end'] / 1024:.1f} | "
                     f"{100 * r['rss_growth']:+.2f} % | {r['rss_kib_peak'] / 1024:.1f} | {r['fds_start']} | "
                     f"{r['fds_end']} |")
    a, b = verdict["graph_rss_kib"]
    fmt = (lambda v: "n/a" if v is None else f"{1000 * v:.0f} ms")
    lines += [f"| **graph** | {a / 1024:.1f} | {b / 1024:.1f} | {100 * verdict['graph_rss_growth']:+.2f} % | | | |", "",
              f"* persons/identities after warm-up: {verdict['identities_after_warmup']}; latency (its arrival - "
              f"the frame's camera_info arrival) median first quarter {fmt(verdict['latency_first_quarter_s'])}, "
              f"last quarter "
              f"{fmt(verdict['latency_last_quarter_s'])}, p95 {fmt(verdict['latency_p95_s'])}",
              f"* Fast DDS entries in /dev/shm (all users): {shm_counts[0]} before, max {shm_during} while running, "
              f"{shm_counts[1]} after the graph stopped; left by the graph: {len(verdict['shm_left'])}",
              f"* samples: {len(samples)}", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run the soak and write its results; return 0 when it passes, else 1."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--every", type=float, default=10.0, help="sampling period [s]")
    parser.add_argument("--graph", type=Path, default=DEFAULT_GRAPH)
    parser.add_argument("--source", choices=("bag", "sim"), default="bag",
                        help="bag: camera_node's scenario replayed from a bag in its place; sim: camera_node live")
    parser.add_argument("--bag", type=Path, default=None, help="with --source bag: replay this bag (default: "
                        "render camera_node's scenario)")
    parser.add_argument("--domain-id", type=int, default=80 + os.getpid() % 10)
    parser.add_argument("--out", type=Path, default=None, help="results folder (default docs/results/reliability)")
    args = parser.parse_args(argv)
    from bifocal_reid_ros.reliability.monitor import Monitor

    work = work_dir("bifocal_soak_")
    env = graph_env(args.domain_id, work / "ros_log")
    nodes = load_graph(args.graph, SIMULATED_WALK)
    use_gallery(nodes, work / "gallery.sqlite")
    warmup_loop_s = scenario_loop_s(nodes)
    rendered = None
    if args.source == "bag":
        nodes, rendered = replay_instead_of_camera(nodes, work, args.bag)
    for spec in nodes:  # the scenario must not end during the soak
        if spec.executable == "camera_node":
            spec.params["loop"] = True
    shm_before = set(shm_segments())
    monitor = Monitor(["rectilinear/camera_info", "persons/identities"], args.domain_id, "soak_monitor")
    runner = GraphRunner(nodes, work / "logs", env)
    duration = 60.0 * args.minutes
    warmup = max(60.0, 0.1 * duration, warmup_loop_s)
    samples, shm_during, died = [], 0, {}
    runner.start()
    t0 = time.time()
    try:
        while time.time() - t0 < duration:
            time.sleep(args.every)
            died = runner.poll()
            if died:
                break
            row = {"t": round(time.time() - t0, 1), "nodes": {}}
            for name, process in runner.processes.items():
                try:
                    row["nodes"][name] = sample(process.pid)
                except (OSError, ValueError):
                    pass
            shm_during = max(shm_during, len(shm_segments()))
            samples.append(row)
            rss_mib = sum(v["rss_kib"] for v in row["nodes"].values()) / 1024
            print(f"soak {row['t']:7.0f} s: graph RSS {rss_mib:.0f} MiB,"
                  f" identities {len(monitor.records['persons/identities'])}", flush=True)
    finally:
        codes = runner.stop()
        latencies = input_latencies(monitor.records["rectilinear/camera_info"], monitor.records["persons/identities"],
                                    t0)
        monitor.close()
        if rendered is not None:
            shutil.rmtree(rendered, ignore_errors=True)  # gigabytes of raw frames
    time.sleep(1.0)
    shm_after = set(shm_segments())
    # Port segments of other domains belong to other ROS users of the machine, not to this graph.
    left = sorted(n for n in shm_after - shm_before - shm_in_use() if shm_domain(n) in (None, args.domain_id))
    verdict = judge(samples, latencies, warmup, left)
    verdict["warmup_s"] = warmup
    if died:
        verdict["failures"].insert(0, "nodes died: " + ", ".join(f"{n} {exit_reason(c)}" for n, c in died.items()))
    verdict["exit_codes"] = codes
    data = {"minutes": args.minutes, "every_s": args.every, "graph": args.graph.name, "verdict": verdict,
            "samples": samples, "latency": [(round(t, 2), round(l, 4)) for t, l in latencies]}
    shm_counts = (len(shm_before), len(shm_after))
    data["source"] = args.source
    write_results("soak" if args.source == "bag" else "soak_sim", data,
                  markdown(args, verdict, samples, shm_during, shm_counts), args.out or RESULTS)
    print("\n".join(verdict["failures"]) or "soak: pass")
    return 1 if verdict["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
