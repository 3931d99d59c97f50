"""Fault runs: crash cycles during enrolment, and kill -9 of every node of a running graph.

``python -m bifocal_reid_ros.reliability.faults [--cycles 100] [--graph config/graph.yaml]``

1. Crash cycles: reid_node alone on one gallery file; a client enrols crops through
   ``gallery/enroll`` back to back while the node is SIGKILLed at a random moment; after each
   kill the file is opened with the ROS-free core: every acknowledged sample must be there,
   and SQLite's integrity check must pass.
2. Kill -9 of each node of the graph in turn, restarted one second later: seconds until its
   own output and the graph's ``persons/identities`` carry stamps from after the restart.

Writes docs/results/reliability/faults.{md,json}; exits 1 when a check fails.
"""
import argparse
import os
import random
import signal
import sqlite3
import sys
import threading
import time
from collections import Counter

import numpy as np

from bifocal_reid_ros.graph import GraphRunner, NodeSpec, load_graph
from bifocal_reid_ros.reliability.common import (DEFAULT_GRAPH, SIMULATED_WALK, clean_shared_memory, graph_env,
                                                 use_gallery, work_dir, write_results)
from bifocal_reid_ros.reliability.procstats import shm_segments

RESUME_LIMIT_S = 10.0


def crash_cycles(cycles: int, domain_id: int, seed: int = 0) -> dict:
    """Kill reid_node with SIGKILL at a random moment of enrolment, ``cycles`` times; return the counts.

    The result counts requests sent, samples acknowledged and stored, and lists failures (a lost
    acknowledged sample, a corrupt gallery file).
    """
    from bifocal_reid_msgs.srv import Enroll
    from bifocal_reid_ros.reid.gallery import Gallery
    from bifocal_reid_ros.reid.matcher import Matcher
    from bifocal_reid_ros.reliability.monitor import Monitor
    from bifocal_reid_ros.ros_io.image import array_to_image

    work = work_dir("bifocal_crash_cycles_")
    env = graph_env(domain_id, work / "ros_log")
    gallery = work / "gallery.sqlite"
    spec = NodeSpec("reid_node", {"view": "rectilinear", "gallery": str(gallery), "feature": "lomo"})
    rng = random.Random(seed)
    crop = np.random.default_rng(seed).integers(0, 256, (128, 48, 3), dtype=np.uint8)
    monitor = Monitor([], domain_id, "crash_cycle_client")
    client = monitor.node.create_client(Enroll, "reid_node/gallery/enroll")
    matcher = Matcher.load("", "lomo")
    acked, sent, failures, kills_in_flight = Counter(), Counter(), [], 0
    started = time.time()
    try:
        for cycle in range(cycles):
            runner = GraphRunner([spec], work / "logs" / f"cycle{cycle:03d}", env)
            runner.start()
            if not client.wait_for_service(timeout_sec=30):
                failures.append(f"cycle {cycle}: service did not come up")
                runner.stop()
                continue
            person = f"p{cycle % 10}"
            delay = rng.uniform(0.2, 1.5)
            killer = threading.Timer(delay, lambda: os.killpg(runner.processes["reid_node"].pid, signal.SIGKILL))
            killer.start()
            process = runner.processes["reid_node"]
            while process.poll() is None:
                sent[person] += 1
                future = client.call_async(Enroll.Request(person_id=person, images=[array_to_image(crop, "rgb8")]))
                deadline = time.time() + 10
                while not future.done() and process.poll() is None and time.time() < deadline:
                    time.sleep(0.005)
                if future.done() and future.result().success:
                    acked[person] += future.result().num_samples
                elif not future.done():
                    kills_in_flight += 1
                    client.remove_pending_request(future)
            killer.join()
            runner.stop()
            try:
                with Gallery.open(gallery, matcher.model_id, matcher.dim, read_only=True) as stored:
                    counts = dict(stored.list())
                with sqlite3.connect(f"file:{gallery}?mode=ro", uri=True) as conn:
                    integrity = conn.execute("PRAGMA integrity_check").fetchone()[0]
            except Exception as err:  # a corrupt file is exactly what this run looks for
                failures.append(f"cycle {cycle}: cannot open the gallery: {err}")
                continue
            lost = {p: n - counts.get(p, 0) for p, n in acked.items() if counts.get(p, 0) < n}
            extra = {p: counts.get(p, 0) - n for p, n in acked.items() if counts.get(p, 0) > sent[p]}
            if lost or extra or integrity != "ok":
                failures.append(f"cycle {cycle}: lost {lost}, more than sent {extra}, integrity {integrity}")
    finally:
        monitor.close()
    return {"cycles": cycles, "acknowledged_samples": sum(acked.values()), "requests_sent": sum(sent.values()),
            "killed_with_a_request_in_flight": kills_in_flight, "stored_samples": sum(counts.values()) if cycles else 0,
            "failures": failures, "seconds": round(time.time() - started, 1)}


def kill_each_node(graph, domain_id: int) -> dict:
    """Kill each node of ``graph`` with SIGKILL and restart it; return how long the outputs took to resume."""
    from bifocal_reid_ros.reliability.monitor import NODE_OUTPUT, Monitor

    work = work_dir("bifocal_kill_each_")
    env = graph_env(domain_id, work / "ros_log")
    nodes = load_graph(graph, SIMULATED_WALK)
    use_gallery(nodes, work / "gallery.sqlite")
    monitor = Monitor(sorted(set(NODE_OUTPUT.values())), domain_id, "kill_each_monitor")
    runner = GraphRunner(nodes, work / "logs", env)
    restarted, rows, killed = [], [], set()
    runner.start()
    try:
        up = monitor.first_after("persons/identities", time.time(), timeout=180)
        if up is None:
            return {"error": "the graph published no persons/identities within 180 s", "nodes": rows}
        for spec in nodes:
            output = NODE_OUTPUT.get(spec.label)
            process = next((r.processes[spec.label] for r in [runner, *restarted] if spec.label in r.processes), None)
            time.sleep(3.0)
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            killed.add(spec.label)
            time.sleep(1.0)
            again = GraphRunner([spec], work / "logs" / f"restart_{spec.label}", env)
            restart_at = time.time()
            again.start()
            restarted.append(again)
            own = monitor.first_after(output, restart_at, RESUME_LIMIT_S * 3) if output else None
            end = monitor.first_after("persons/identities", restart_at, RESUME_LIMIT_S * 3)
            rows.append({"node": spec.label, "output": output,
                         "own_output_resumed_s": None if own is None else round(own - restart_at, 2),
                         "identities_resumed_s": None if end is None else round(end - restart_at, 2),
                         "others_alive": set(runner.poll()) <= killed and not any(r.poll() for r in restarted)})
            print(f"kill -9 {spec.label}: {rows[-1]}", flush=True)
    finally:
        for r in restarted:
            r.stop()
        runner.stop()
        monitor.close()
    return {"graph": str(graph.name), "nodes": rows}


def markdown(result: dict) -> str:
    """Return the fault results as a markdown report."""
    c, k = result["crash_cycles"], result["kill_each"]
    lines = ["# Faults", "", "`python -m bifocal_reid_ros.reliability.faults` (this machine: 2 cores).", "",
             "## Crash cycles during enrolment (reid_node, kill -9 at a random moment)", "",
             f"* cycles: {c['cycles']}, enrol requests sent: {c['requests_sent']}, acknowledged samples: "
             f"{c['acknowledged_samples']}, stored at the end: {c['stored_samples']}",
             f"* kills with a request in flight: {c['killed_with_a_request_in_flight']}",
             f"* failures (lost acknowledged sample, corrupt file): {len(c['failures'])}",
             *[f"  * {f}" for f in c["failures"][:20]], f"* run time: {c['seconds']} s", "",
             f"## kill -9 of each node of {k.get('graph', '?')}, restarted after 1 s", ""]
    if "error" in k:
        lines.append(f"error: {k['error']}")
    lines += ["| node | judged by | own output resumed [s] | persons/identities resumed [s] | others alive |",
              "|---|---|---|---|---|"]
    for row in k.get("nodes", []):
        lines.append(f"| {row['node']} | {row['output']} | {row['own_output_resumed_s']} | "
                     f"{row['identities_resumed_s']} | {row['others_alive']} |")
    lines += ["", f"Fast DDS /dev/shm entries before / after the runs (after `fastdds shm clean`): "
              f"{result['shm_before']} / {result['shm_after']}", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run the fault experiments and write their results; return 0 when they pass, else 1."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=100)
    parser.add_argument("--graph", type=lambda p: __import__("pathlib").Path(p), default=DEFAULT_GRAPH)
    parser.add_argument("--domain-id", type=int, default=90 + os.getpid() % 10)
    parser.add_argument("--skip-kill-each", action="store_true")
    args = parser.parse_args(argv)
    shm_before = len(shm_segments())
    crash = crash_cycles(args.cycles, args.domain_id)
    print(f"crash cycles: {crash}", flush=True)
    kill = ({"nodes": [], "graph": args.graph.name} if args.skip_kill_each
            else kill_each_node(args.graph, args.domain_id))
    clean_shared_memory()
    result = {"crash_cycles": crash, "kill_each": kill, "shm_before": shm_before, "shm_after": len(shm_segments())}
    write_results("faults", result, markdown(result))
    rows = kill.get("nodes", [])
    ok = not crash["failures"] and "error" not in kill and all(
        r["own_output_resumed_s"] is not None and r["own_output_resumed_s"] < RESUME_LIMIT_S and r["others_alive"]
        for r in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
