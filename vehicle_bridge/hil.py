"""``icoil hil``: one parking episode over real SocketCAN vcan, end to end.

controller -> Zenoh -> bridge -> vcan0 -> ECU -> plant/actuation -> twin -> plant/state -> ECU
-> vcan0 -> bridge -> odom -> controller. On the host: a router, the twin in plant mode under
``/car`` and the controller (``icoil drive --mode co --ns /car --boxes ground-truth
--actuation-delay 0.1``: the sim command but the namespace and the loop's delay, which covers
the controller's compute too). The bridge
and the ECU run on vcan0: directly where the kernel has vcan, otherwise inside a virtme-ng VM
(qemu, software emulation) as Zenoh clients of the host's router, reached through qemu's user
network (docs/hil.md). Exit 0 on a successful park;
``--out`` gets the twin's episode record, with a ``hil`` entry added (where, timings, the
bridge's and the ECU's last diagnostics).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from .hil_probe import LoopProbe

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
NS = "/car"
GUEST_HOST_IP = "10.0.2.2"   # qemu user networking: the host's 127.0.0.1 as the guest sees it


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_quiet(args: list[str]) -> subprocess.CompletedProcess:
    """``subprocess.run`` captured; a program that is not installed is a failure (exit 127),
    not an exception (a minimal image without kmod or iproute2 has no modprobe / ip)."""
    try:
        return subprocess.run(args, capture_output=True)
    except FileNotFoundError:
        return subprocess.CompletedProcess(args, 127, b"", f"{args[0]}: not installed".encode())


def vcan_on_host(channel: str = "vcan0") -> bool:
    """True when ``channel`` exists or can be created here (kernel with vcan, root)."""
    if _run_quiet(["ip", "link", "show", channel]).returncode == 0:
        return True
    _run_quiet(["modprobe", "vcan"])
    ok = _run_quiet(["ip", "link", "add", "dev", channel, "type", "vcan"]).returncode == 0
    if ok:
        _run_quiet(["ip", "link", "set", "up", channel])
    return ok


def icoil(*args: str) -> list[str]:
    return [sys.executable, "-m", "keyspace.cli_main", *args]


def can_endpoint_commands(zenoh: dict[str, list[str]], ready_dir: Path, extra: tuple[str, ...] = (),
                          odom_rate_hz: float = 50.0, status_rate_hz: float = 20.0,
                          can_rates: str = "nominal", yaw_source: str = "gyro") -> dict[str, list[str]]:
    """The bridge and the ECU on socketcan vcan0, as the host or the guest runs them;
    ``zenoh`` gives each its Zenoh options (``--connect ...`` or ``--zenoh-config ...``).
    The bridge integrates yaw from the car's gyro (WHEEL_ODOM.YAW_RATE, the twin's true yaw
    rate) by default: dead reckoning from the steering angle drifted 4-8 cm (docs/hil.md)."""
    z = ["--can-rates", can_rates, *extra]
    return {
        "ecu": icoil("ecu", "--interface", "socketcan", "--channel", "vcan0", "--plant", "twin", "--ns", NS,
                     "--ready-file", str(ready_dir / "ecu.ready"), *zenoh["ecu"], *z),
        "bridge": icoil("bridge", "--interface", "socketcan", "--channel", "vcan0", "--ns", NS, "--auto-enable",
                        "--yaw-source", yaw_source, "--odom-rate", str(odom_rate_hz), "--status-rate", str(status_rate_hz),
                        "--ready-file", str(ready_dir / "bridge.ready"), *zenoh["bridge"], *z),
    }


def guest_script(rw: Path, max_s: float, scale: float = 1.0, can_rates: str = "hil",
                 router_port: int = 7447) -> str:
    """The VM's /init work: vcan0, the network, the ECU and the bridge until ``rw/stop``
    appears. No router in the guest: both are Zenoh clients of the host's router, which qemu's
    user network shows the guest at GUEST_HOST_IP (the host's loopback). The guest's stdout
    does not reach the host: logs go to ``rw``. The waits poll the ready and stop files
    every 0.5 s and 1 s: each poll forks a ``sleep``, which the emulated CPU pays for while
    the ECU and the bridge need it."""
    z = ["--zenoh-mode", "client", "--connect", f"tcp/{GUEST_HOST_IP}:{router_port}"]
    cmds = can_endpoint_commands({"ecu": z, "bridge": z}, rw, ("--timeout-scale", str(scale)), odom_rate_hz=20.0,
                                 status_rate_hz=10.0, can_rates=can_rates)
    q = shlex.join
    return f"""#!/bin/sh
exec > {rw}/guest.log 2>&1
set -x
date +%s.%N > {rw}/boot.time
modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0 || echo VCAN_FAILED
modprobe virtio_net; ip link set lo up; ip addr add 10.0.2.15/24 dev eth0; ip link set eth0 up
cd {REPO}
set +x
{q(cmds["ecu"])} > {rw}/ecu.log 2>&1 &
ECU=$!
{q(cmds["bridge"])} > {rw}/bridge.log 2>&1 &
BRIDGE=$!
n=0
while {{ [ ! -e {rw}/ecu.ready ] || [ ! -e {rw}/bridge.ready ]; }} && [ ! -e {rw}/stop ] && [ $n -lt 600 ]; do sleep 0.5; n=$((n+1)); done
echo "ready: cpu ticks at uptime $(cut -d' ' -f1 /proc/uptime):"
for p in $ECU $BRIDGE; do echo "pid $p $(cut -d' ' -f2,14,15 /proc/$p/stat)"; done
head -1 /proc/stat
n=0
while [ ! -e {rw}/stop ] && [ $n -lt {int(max_s)} ]; do sleep 1; n=$((n+1)); done
echo "cpu ticks (utime stime, 1/100 s) at uptime $(cut -d' ' -f1 /proc/uptime):"
for p in $ECU $BRIDGE; do echo "pid $p $(cut -d' ' -f2,14,15 /proc/$p/stat)"; done
head -1 /proc/stat
kill -TERM $BRIDGE; wait $BRIDGE; echo "bridge rc=$?"
kill -TERM $ECU; wait $ECU; echo "ecu rc=$?"
ip -s link show vcan0
echo done > {rw}/guest.done
"""


def find_kernel(cache: Path) -> Path | None:
    marker = cache / "kernel.path"
    if marker.is_file() and Path(marker.read_text().strip()).is_file():
        return Path(marker.read_text().strip())
    found = sorted(cache.glob("kernel/boot/vmlinuz-*"))
    return found[-1] if found else None


def run_setup(cache: Path) -> int:
    return subprocess.call(["bash", str(REPO / "tools" / "hil_setup.sh"), str(cache)],
                           env=dict(os.environ, PYTHON=sys.executable))


def _wait_files(paths: list[Path], timeout_s: float, alive) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(p.exists() for p in paths):
            return True
        if not alive():
            return False
        time.sleep(0.2)
    return False


def _stop(proc: subprocess.Popen | None, timeout_s: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def _last_line(path: Path, prefix: str) -> str:
    if not path.is_file():
        return ""
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.startswith(prefix)]
    return lines[-1][len(prefix):].strip() if lines else ""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="icoil hil", description=__doc__.split("\n\n")[0])
    p.add_argument("--level", default="easy", choices=("easy", "normal", "hard"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", metavar="FILE.json", help="write the episode record here")
    p.add_argument("--setup", action="store_true", help="install/fetch what the VM needs into --cache, then run")
    p.add_argument("--setup-only", action="store_true", help="only the set-up")
    p.add_argument("--cache", default=str(REPO / ".hil"), help="set-up cache folder (default .hil/)")
    p.add_argument("--where", default="auto", choices=("auto", "host", "vm"),
                   help="where vcan0 lives: the host's kernel, a VM, or auto (host when it has vcan)")
    p.add_argument("--timeout", type=float, default=60.0, metavar="S", help="episode timeout, sim s (default 60)")
    p.add_argument("--boot-timeout", type=float, default=300.0, metavar="S",
                   help="wall seconds to wait for the bridge and the ECU to come up")
    p.add_argument("--vm-cpus", type=int, default=1, help="guest CPUs (default 1: the host needs the rest)")
    p.add_argument("--vm-timeout-scale", type=float, default=3.0, metavar="K",
                   help="safety timeouts x K for the bridge and the ECU in the emulated VM (default 3)")
    p.add_argument("--vm-nice", type=int, default=-10, metavar="N",
                   help="run qemu at this niceness when root (default -10: the emulated CPU is the "
                        "bottleneck; 0 leaves it alone)")
    p.add_argument("--host-nice", type=int, default=-5, metavar="N",
                   help="run the host's router, twin and controller at this niceness when root "
                        "(default -5: real time against other load; 0 leaves them alone)")
    p.add_argument("--actuation-delay", type=float, default=0.1, metavar="S",
                   help="the controller's actuation delay (icoil drive --actuation-delay; default 0.1: "
                        "the loop answers a state after 50-110 ms and the twin applies it at its next "
                        "50 ms frame)")
    p.add_argument("--kvm", action="store_true", help="let qemu use KVM (default: software emulation)")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record every topic of the run on the host (icoil record): the twin's truth, "
                        "the bridge's odometry, the commands, the actuation; for icoil inspect / play")
    p.add_argument("--logs", metavar="DIR", help="keep every process's log here (default: a folder in --cache)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


class HILError(RuntimeError):
    """The episode could not run (set-up missing, a process that did not come up); ``code`` is
    the exit status (2: fix the set-up or the options)."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


def run(args: argparse.Namespace) -> tuple[int, dict | None]:
    """One HIL episode (``args`` from :func:`build_parser`): (exit status, the episode record,
    None after a set-up only). Raises :class:`HILError` when it cannot run; everything started
    is stopped before it returns or raises."""
    _exit_on_sigterm()
    cache = Path(args.cache).resolve()
    if args.setup_only:
        return run_setup(cache), None
    where = args.where
    if where == "auto":
        where = "host" if vcan_on_host() else "vm"
    elif where == "host" and not vcan_on_host():
        raise HILError("this kernel has no vcan (try --where vm)", code=2)
    if args.setup and where == "vm":  # a kernel with vcan needs no VM set-up
        rc = run_setup(cache)
        if rc:
            return rc, None
    run_dir = Path(args.logs).resolve() if args.logs else cache / f"run-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("stop", "ecu.ready", "bridge.ready", "guest.done"):
        (run_dir / stale).unlink(missing_ok=True)
    port = free_port()
    router_ep = f"tcp/127.0.0.1:{port}"
    procs: dict[str, subprocess.Popen] = {}
    logs = {}

    def start(name: str, cmd: list[str], **kw) -> subprocess.Popen:
        logs[name] = open(run_dir / f"{name}.log", "w")
        log.info("start %s: %s", name, shlex.join(cmd))
        if args.host_nice and os.geteuid() == 0 and name != "vm":
            cmd = ["nice", "-n", str(args.host_nice), *cmd]
        procs[name] = subprocess.Popen(cmd, cwd=REPO, stdout=logs[name], stderr=subprocess.STDOUT, **kw)
        return procs[name]

    t0 = time.monotonic()
    timings: dict[str, float] = {}
    out = Path(args.out).resolve() if args.out else run_dir / "episode.json"
    out.unlink(missing_ok=True)
    rc = 1
    final_odom = None
    loop_ms: dict = {}
    try:
        if where == "vm":
            kernel = find_kernel(cache)
            vng = shutil.which("vng", path=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}")
            if kernel is None or vng is None:
                raise HILError(f"no VM set-up in {cache} (run `icoil hil --setup-only`)", code=2)
            start("router", icoil("router", "--listen", router_ep))
            script = run_dir / "guest.sh"
            script.write_text(guest_script(run_dir, args.boot_timeout + args.timeout + 120, args.vm_timeout_scale,
                                           router_port=port))
            script.chmod(0o755)
            qemu = "-netdev user,id=n1 -device virtio-net-pci,netdev=n1"
            nice = ["nice", "-n", str(args.vm_nice)] if args.vm_nice and os.geteuid() == 0 else []
            cmd = [*nice, vng, "--run", str(kernel), "--rwdir", str(run_dir), "--memory", "1G", "--cpus", str(args.vm_cpus),
                   f"--qemu-opts={qemu}", "--exec", f"sh {script}"]
            if not args.kvm:
                cmd.insert(len(nice) + 3, "--disable-kvm")
            start("vm", cmd, env=dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}"),
                  stdin=subprocess.DEVNULL)
        else:
            start("router", icoil("router", "--listen", router_ep))
            z = ["--connect", router_ep]
            for name, cmd in can_endpoint_commands({"ecu": z, "bridge": z}, run_dir).items():
                start(name, cmd)
        endpoints = [procs[n] for n in procs if n in ("vm", "ecu", "bridge")]
        if not _wait_files([run_dir / "ecu.ready", run_dir / "bridge.ready"], args.boot_timeout,
                           lambda: all(p.poll() is None for p in endpoints)):
            raise HILError(f"the bridge/ECU did not come up ({where}); logs in {run_dir}")
        timings["can_endpoints_up_s"] = round(time.monotonic() - t0, 1)
        if not _wait_for_odom(router_ep, args.boot_timeout):
            raise HILError(f"no {NS}/odom from the bridge reached the host; logs in {run_dir}")
        timings["odom_on_host_s"] = round(time.monotonic() - t0, 1)
        z = ["--connect", router_ep]
        if args.record:
            start("recorder", icoil("record", str(Path(args.record).resolve()), *z))
        # the 0.1 s delay was measured for the whole loop, compute included: no latency on top
        start("controller", icoil("drive", "--mode", "co", "--ns", NS, "--boxes", "ground-truth",
                                  "--actuation-delay", str(args.actuation_delay),
                                  "--no-latency-compensation", *z))
        if not _wait_for_node(router_ep, f"{NS}/icoil_co", 120):
            raise HILError(f"the controller did not come up; logs in {run_dir}")
        from keyspace import msgs, topics

        t_ep = time.monotonic()
        with _session(router_ep) as monitor:  # the bridge's odometry when the judge decides, for the record
            odom = monitor.create_subscription(topics.ODOM.resolve(NS), topics.ODOM.typename, latest_only=True)
            at_end: list = []

            def on_status(msg, info) -> None:
                if msg.outcome != msg.RUNNING and not at_end:
                    at_end.append(odom.latest())
            monitor.create_subscription(topics.EPISODE_STATUS.resolve(NS), topics.EPISODE_STATUS.typename, on_status)
            probe, probe_lock = LoopProbe(), threading.Lock()
            for spec, hook in ((topics.PLANT_STATE, probe.on_state), (topics.ODOM, probe.on_odom),
                               (topics.CONTROL_CMD, probe.on_cmd), (topics.PLANT_ACTUATION, probe.on_actuation)):
                def on_msg(msg, info, hook=hook) -> None:
                    with probe_lock:
                        hook(time.perf_counter_ns())
                monitor.create_subscription(spec.resolve(NS), spec.typename, on_msg)
            twin = start("twin", icoil("twin", "--plant", "--ns", NS, "--level", args.level, "--seed", str(args.seed),
                                       "--no-cameras", "--timeout", str(args.timeout), "--out", str(out), *z))
            try:
                twin_rc = twin.wait(args.timeout * 2 + 60)
            except subprocess.TimeoutExpired:
                raise HILError("the twin did not finish in time")
            with probe_lock:
                loop_ms = probe.summary()
            last = at_end[0] if at_end else odom.latest()
            if last is not None:
                final_odom = [round(v, 4) for v in msgs.odometry_state(last[0])[:3]]
        timings["episode_wall_s"] = round(time.monotonic() - t_ep, 1)
        rc = 0 if twin_rc == 0 else 1
    finally:
        _stop(procs.get("controller"))
        _stop(procs.get("recorder"))  # SIGTERM finalizes the file
        (run_dir / "stop").write_text("stop\n")
        for name in ("bridge", "ecu"):
            _stop(procs.get(name))
        if "vm" in procs:
            try:
                procs["vm"].wait(120)
            except subprocess.TimeoutExpired:
                _stop(procs["vm"])
        _stop(procs.get("twin"))
        _stop(procs.get("router"))
        for f in logs.values():
            f.close()
        timings["total_s"] = round(time.monotonic() - t0, 1)
    return _report(out, args, where, run_dir, timings, rc, final_odom, loop_ms)


def _exit_on_sigterm() -> None:
    """SIGTERM (CI's ``timeout``) raises SystemExit, so the ``finally`` tears everything down:
    without it qemu, the router and the twin outlived the launcher."""
    import signal

    def _term(signum, frame):
        raise SystemExit(128 + signum)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _term)


def _report(out: Path, args, where: str, run_dir: Path, timings: dict, rc: int,
            final_odom: list[float] | None = None, loop_ms: dict | None = None) -> tuple[int, dict]:
    if not out.is_file():
        raise HILError(f"no episode record; logs in {run_dir}")
    record = json.loads(out.read_text())
    record["hil"] = {"where": where, "timings": timings, "logs": str(run_dir),
                     "bridge_diagnostics": _last_line(run_dir / "bridge.log", "icoil bridge:"),
                     "bridge_final_odom": final_odom, "loop_latency_ms": loop_ms or {}}
    goal = record.get("goal_pose")
    if final_odom and goal:  # where the controller believed the car was, against the goal
        record["hil"]["odom_position_error_m"] = round(math.hypot(final_odom[0] - goal[0], final_odom[1] - goal[1]), 4)
    out.write_text(json.dumps(record, indent=2))
    return (0 if rc == 0 and record.get("outcome") == "success" else 1), record


def _session(router_ep: str):
    from keyspace.node import Node
    from keyspace.session import SessionConfig

    return Node("hil_launcher", NS, config=SessionConfig(connect=(router_ep,)))


def _wait_for_odom(router_ep: str, timeout_s: float) -> bool:
    from keyspace import topics

    with _session(router_ep) as node:
        sub = node.create_subscription(topics.ODOM.resolve(NS), topics.ODOM.typename)
        return sub.wait(timeout_s, after=0) is not None


def _wait_for_node(router_ep: str, fqn: str, timeout_s: float) -> bool:
    from keyspace.graph import GraphView

    with _session(router_ep) as node:
        graph = GraphView(node.session)
        try:
            return graph.wait_for(lambda g: fqn in g.nodes(), timeout_s)
        finally:
            graph.close()

