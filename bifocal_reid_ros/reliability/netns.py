"""The graph split over two network namespaces joined by a veth pair (two "hosts" on one machine).

``python -m bifocal_reid_ros.reliability.netns [--seconds 30] [--cut 10] [--graph config/graph.yaml]``

Needs root (ip netns). Creates namespaces ``bifocal_a_<pid>`` / ``bifocal_b_<pid>`` with
10.77.<n>.1/24 and .2/24 on the veth ends (addresses exist only inside these namespaces),
runs camera_node + dewarp_node in A and the rest of the graph plus an observer in B with
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (multicast over the veth), measures what crosses the
link (rate, Mbit/s), cuts the link (``ip link set down``) for ``--cut`` s, restores it and
times the recovery. The namespaces are removed at the end, also on failure.
Writes docs/results/reliability/netns.{md,json}; exits 1 when discovery or recovery fails.

Internal modes: ``--half a|b`` runs that half's nodes (inside its namespace, via ip netns exec).
"""
import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from bifocal_reid_ros.graph import GraphRunner, load_graph
from bifocal_reid_ros.reliability.common import DEFAULT_GRAPH, SIMULATED_WALK, graph_env, use_gallery, write_results

HALF_A = ("camera_node", "dewarp_node")
CROSSING = ["rectilinear/image_raw", "fisheye/dewarped/image", "stereo/rectilinear/image_rect",
            "stereo/rectilinear/camera_info"]
END = "persons/identities"
# Fast DDS asks for 16 MB socket buffers (config/fastdds_profile.xml) and gets at most these
# limits (doubled): raised where the kernel lets a namespace, reported either way.
NAMESPACE_SYSCTLS = {"net.core.rmem_max": 16777216, "net.core.wmem_max": 16777216}


def ip(*args, check=True):
    """Run ``ip`` with ``args``; return the completed process (CalledProcessError on failure with ``check``)."""
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True)


class Namespaces:
    """Two network namespaces joined by a veth pair, created on entering and deleted on leaving."""

    def __init__(self, tag: int):
        self.a, self.b = f"bifocal_a_{tag}", f"bifocal_b_{tag}"
        self.veth_a, self.veth_b = f"bfa{tag % 100000}", f"bfb{tag % 100000}"
        subnet = tag % 250 + 1
        self.addr_a, self.addr_b = f"10.77.{subnet}.1", f"10.77.{subnet}.2"

    def __enter__(self):
        try:
            for ns in (self.a, self.b):
                ip("netns", "add", ns)
                ip("-n", ns, "link", "set", "lo", "up")
            ip("link", "add", self.veth_a, "netns", self.a, "type", "veth", "peer", "name", self.veth_b,
               "netns", self.b)
            for ns, dev, addr in ((self.a, self.veth_a, self.addr_a), (self.b, self.veth_b, self.addr_b)):
                ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
                ip("-n", ns, "link", "set", dev, "up")
                ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # DDS discovery multicast
            self.sysctls = {ns: self.tune(ns) for ns in (self.a, self.b)}
        except BaseException:
            self.__exit__()
            raise
        return self

    @staticmethod
    def tune(ns: str) -> dict:
        """Apply NAMESPACE_SYSCTLS in ``ns`` where allowed; return {key: value in effect}."""
        out = {}
        for key, value in NAMESPACE_SYSCTLS.items():
            subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-q", "-w", f"{key}={value}"], capture_output=True)
            read = subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-n", key], capture_output=True, text=True)
            out[key] = int(read.stdout) if read.returncode == 0 else None
        return out

    def link(self, up: bool):
        """Bring the veth link up or down (from namespace A's end)."""
        ip("-n", self.a, "link", "set", self.veth_a, "up" if up else "down")

    def __exit__(self, *exc):
        for ns in (self.a, self.b):  # deleting a namespace deletes its veth end (and the pair)
            ip("netns", "del", ns, check=False)


def run_half(half: str, graph: Path, work: Path, domain_id: int) -> int:
    """Run half ``a`` or ``b`` of the graph until SIGTERM or SIGINT; return 0."""
    nodes = [s for s in load_graph(graph, SIMULATED_WALK) if (s.label in HALF_A) == (half == "a")]
    use_gallery(nodes, work / "gallery.sqlite")
    runner = GraphRunner(nodes, work / f"logs_{half}", graph_env(domain_id, work / f"ros_log_{half}", "SUBNET"))
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    runner.start()
    while not stop:
        time.sleep(0.2)
        dead = runner.poll()
        if dead:
            print(f"half {half}: nodes exited {dead}", flush=True)
    runner.stop()
    return 0


def observe(args, ns: Namespaces, work: Path) -> dict:
    """Run in namespace B: start both halves, measure, cut and restore the link."""
    from bifocal_reid_ros.reliability.monitor import Monitor

    os.environ.update(graph_env(args.domain_id, work / "ros_log_monitor", "SUBNET"))
    me = [sys.executable, "-m", "bifocal_reid_ros.reliability.netns", "--graph", str(args.graph),
          "--work", str(work), "--domain-id", str(args.domain_id)]
    halves = [subprocess.Popen(["ip", "netns", "exec", ns.a, *me, "--half", "a"], start_new_session=True),
              subprocess.Popen([*me, "--half", "b"], start_new_session=True)]
    monitor = Monitor([*CROSSING, END], args.domain_id, "netns_monitor")
    result = {"namespaces": [ns.a, ns.b], "addresses": [ns.addr_a, ns.addr_b], "discovery": "SUBNET"}
    try:
        t0 = time.time()
        first = monitor.first_after(END, t0, timeout=240)
        result["discovery_to_first_identity_s"] = None if first is None else round(first - t0, 1)
        if first is None:
            result["error"] = "no persons/identities across the namespaces within 240 s"
            return result
        time.sleep(5.0)
        a = time.time()
        time.sleep(args.seconds)
        b = time.time()
        result["before_cut"] = {t: monitor.stats(t, a, b) for t in [*CROSSING, END]}
        ns.link(False)
        cut = time.time()
        time.sleep(args.cut)
        cut_end = time.time()
        result["during_cut"] = {t: monitor.stats(t, cut + 1.0, cut_end) for t in [*CROSSING, END]}
        ns.link(True)
        restored = time.time()
        back = {t: monitor.first_after(t, restored, timeout=60) for t in [*CROSSING, END]}
        result["recovery_s"] = {t: None if v is None else round(v - restored, 2) for t, v in back.items()}
        time.sleep(max(5.0, args.seconds / 2))
        after = time.time()
        result["after_restore"] = {t: monitor.stats(t, after - max(5.0, args.seconds / 2), after)
                                   for t in [*CROSSING, END]}
        result["cut_s"] = args.cut
    finally:
        monitor.close()
        for half in halves:
            os.killpg(half.pid, signal.SIGINT)
        for half in halves:
            try:
                half.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(half.pid, signal.SIGKILL)
    return result


def markdown(r: dict) -> str:
    """Return the namespace results as a markdown report."""
    lines = ["# Graph across two network namespaces", "",
             "`python -m bifocal_reid_ros.reliability.netns` (this machine: 2 cores): camera_node + dewarp_node in "
             f"namespace A ({r['addresses'][0]}), the rest of config/graph.yaml and the observer in B "
             f"({r['addresses'][1]}), veth pair, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, the project's Fast DDS profile.",
             ""]
    if "error" in r:
        return "\n".join(lines + [f"**FAIL**: {r['error']}", ""])
    lines += [f"Discovery: first persons/identities in B {r['discovery_to_first_identity_s']} s after the start.", "",
              "| topic (in B) | before cut [Hz] | [Mbit/s] | latency p50 [ms] | during cut [Hz] | recovery [s] | "
              "after restore [Hz] |", "|---|---|---|---|---|---|---|"]
    for t, s in r["before_cut"].items():
        lat = s["latency_p50_s"]
        lines.append(f"| {t} | {s['rate_hz']:.2f} | {s['mbit_s']:.1f} | {'' if lat is None else f'{1000 * lat:.0f}'} | "
                     f"{r['during_cut'][t]['rate_hz']:.2f} | {r['recovery_s'][t]} | "
                     f"{r['after_restore'][t]['rate_hz']:.2f} |")
    lines += ["", f"Link down for {r['cut_s']} s (`ip link set <veth> down` in A), then up; recovery = first "
              "message stamped after the restore."]
    if "sysctls" in r:
        effect = next(iter(r["sysctls"]["in_effect"].values()))
        lines.append("Kernel settings in both namespaces (asked -> in effect): " + ", ".join(
            f"{k} {v} -> {effect.get(k)}" for k, v in r["sysctls"]["asked"].items()))
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run the namespace experiment (or one half of it, or its observer); return the exit code.

    The experiment needs root (2 without); 0 when it passes, else 1.
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--graph", type=Path, default=DEFAULT_GRAPH)
    parser.add_argument("--seconds", type=float, default=30.0, help="throughput window before the cut")
    parser.add_argument("--cut", type=float, default=10.0, help="seconds the link stays down")
    parser.add_argument("--domain-id", type=int, default=70 + os.getpid() % 10)
    parser.add_argument("--half", choices=("a", "b"))
    parser.add_argument("--observe", nargs=2, metavar=("NS_A", "NS_B"))
    parser.add_argument("--tag", type=int, default=os.getpid())
    parser.add_argument("--work", type=Path)
    args = parser.parse_args(argv)
    if args.half:
        return run_half(args.half, args.graph, args.work, args.domain_id)
    if args.observe:
        ns = Namespaces(args.tag)
        result = observe(args, ns, args.work)
        (args.work / "result.json").write_text(json.dumps(result))
        return 0
    if os.geteuid() != 0:
        print("netns: needs root (ip netns add)", file=sys.stderr)
        return 2
    import tempfile
    work = Path(tempfile.mkdtemp(prefix="bifocal_netns_"))
    with Namespaces(args.tag) as ns:
        subprocess.run(["ip", "netns", "exec", ns.b, sys.executable, "-m", "bifocal_reid_ros.reliability.netns",
                        "--observe", ns.a, ns.b, "--tag", str(args.tag), "--work", str(work), "--graph",
                        str(args.graph), "--seconds", str(args.seconds), "--cut", str(args.cut),
                        "--domain-id", str(args.domain_id)], check=False)
    left = [n for n in (ns.a, ns.b) if n in ip("netns", "list").stdout]
    path = work / "result.json"
    result = json.loads(path.read_text()) if path.is_file() else {"error": "the observer wrote no result",
                                                                  "addresses": [ns.addr_a, ns.addr_b]}
    result["namespaces_left"] = left
    result["sysctls"] = {"asked": NAMESPACE_SYSCTLS, "in_effect": ns.sysctls}
    write_results("netns", result, markdown(result))
    ok = "error" not in result and not left and all(v is not None for v in result["recovery_s"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
