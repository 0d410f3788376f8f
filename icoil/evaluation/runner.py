"""One evaluation chunk: a contiguous run of seeds of one method and level, run exactly as a
user runs them: a Zenoh router of its own (own port, own ROS domain), `icoil drive`, `icoil
perceive` when boxes or BEV come from perception, and `icoil twin --lockstep --episodes N`.

A chunk is a plain function of plain data, so a process pool or a Ray task runs it unchanged.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

METHODS = ("icoil", "il", "co")


@dataclass(frozen=True, kw_only=True)
class ChunkTask:
    method: str
    level: str
    seeds: tuple[int, ...]
    boxes: str = "perception"
    start: str = "random"
    n_obstacles: int | None = None
    n_moving: int | None = None
    domain_id: int = 0
    timeout_s: float | None = None
    extra_drive_args: tuple[str, ...] = ()
    # record each episode's key space (every topic) and keep the MCAP of those that fail, as
    # <record_dir>/<method>_<level>_<seed>.mcap, on the machine that runs the chunk
    record_dir: str | None = None

    @property
    def needs_perception(self) -> bool:
        return self.boxes == "perception" or self.method in ("il", "icoil")


@dataclass
class ChunkResult:
    task: dict
    records: list[dict] = field(default_factory=list)
    stats: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    error: str | None = None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _icoil(args: list[str], env: dict, log) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", *args], env=env,
                            stdout=log, stderr=subprocess.STDOUT)


def _wait_for_controller(endpoint: str, task: "ChunkTask", procs: list, timeout_s: float = 120.0) -> list[str]:
    """Wait until the controller (and perception) have declared their endpoints; returns the
    topics still missing. A fixed sleep let the first episode start before an iCOIL controller
    (model load, ONNX export, CasADi build) subscribed to the parking task."""
    from keyspace import topics
    from keyspace.graph import wait_for_endpoints
    from keyspace.keys import EntityKind
    from keyspace.session import SessionConfig, close_session, open_session

    wanted = [(EntityKind.SUBSCRIPTION, topics.PARKING_TASK.resolve("/twin")),
              (EntityKind.PUBLISHER, topics.CONTROL_CMD.resolve("/twin"))]
    if task.needs_perception:
        wanted.append((EntityKind.PUBLISHER, topics.DETECTIONS.resolve("/twin")))
    session = open_session(SessionConfig(connect=(endpoint,), domain_id=task.domain_id))
    try:
        missing = wait_for_endpoints(session, task.domain_id, wanted, timeout_s,
                                     alive=lambda: all(p.poll() is None for p in procs))
    finally:
        close_session(session)
    return [t for _, t in missing]


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run ``task``'s episodes; never raises (errors come back in ``ChunkResult.error``)."""
    from keyspace.session import EmbeddedRouter

    t0 = time.perf_counter()
    result = ChunkResult(task=asdict(task))
    ep = f"tcp/127.0.0.1:{_free_port()}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(task.domain_id))
    env.pop("ZENOH_SESSION_CONFIG_URI", None)
    env.pop("ZENOH_CONFIG_OVERRIDE", None)
    zargs = ["--connect", ep]
    with tempfile.TemporaryDirectory(prefix="icoil_chunk_") as tmp, EmbeddedRouter(listen=(ep,)):
        tmpd = Path(tmp)
        log = open(tmpd / "nodes.log", "w")
        procs = []
        try:
            if task.needs_perception:
                procs.append(_icoil(["perceive", "--ns", "/twin", *zargs], env, log))
            procs.append(_icoil(["drive", "--mode", task.method, "--ns", "/twin", "--boxes", task.boxes,
                                 "--stats-out", str(tmpd / "stats.json"), *task.extra_drive_args, *zargs], env, log))
            missing = _wait_for_controller(ep, task, procs)
            if missing:
                raise RuntimeError(f"the controller did not come up ({', '.join(missing)} missing)")
            seeds = list(task.seeds)
            # recording: one twin run per seed, so that each episode gets a file of its own
            runs = [(s_, s_) for s_ in sorted(seeds)] if task.record_dir else _runs(seeds)
            for lo, hi in runs:
                args = ["twin", "--level", task.level, "--seed", str(lo), "--episodes", str(hi - lo + 1),
                        "--lockstep", "--start", task.start, "--command-wait", "10",
                        "--out", str(tmpd / f"rec_{lo}.json"), *zargs]
                if task.n_obstacles is not None:
                    args += ["--n-obstacles", str(task.n_obstacles)]
                if task.n_moving is not None:
                    args += ["--n-moving", str(task.n_moving)]
                if task.timeout_s:
                    args += ["--timeout", str(task.timeout_s)]
                if not task.needs_perception:
                    args.append("--no-cameras")
                if task.record_dir:
                    data = _recorded(task, lo, ep, tmpd, lambda: _icoil(args, env, log).wait())
                else:
                    _icoil(args, env, log).wait()
                    data = json.loads((tmpd / f"rec_{lo}.json").read_text())
                result.records += data if isinstance(data, list) else [data]
        except Exception as exc:  # a chunk reports, the campaign goes on
            result.error = f"{type(exc).__name__}: {exc}"
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
            log.close()
            stats = tmpd / "stats.json"
            if stats.exists():
                result.stats = json.loads(stats.read_text())
            if result.error:
                result.error += "\n" + (tmpd / "nodes.log").read_text()[-2000:]
    result.wall_s = time.perf_counter() - t0
    return result


def _recorded(task: ChunkTask, seed: int, endpoint: str, tmpd: Path, run) -> list[dict]:
    """Run one episode (``run()``) with a recorder on; keep its MCAP when it did not park."""
    from keyspace.session import SessionConfig, close_session, open_session
    from replay.record import Recorder

    mcap = tmpd / f"rec_{seed}.mcap"
    session = open_session(SessionConfig(connect=(endpoint,), domain_id=task.domain_id))
    try:
        with Recorder(session, mcap, domain_id=task.domain_id):
            run()
            time.sleep(0.3)   # the last commands and statuses in flight
    finally:
        close_session(session)
    data = json.loads((tmpd / f"rec_{seed}.json").read_text())
    records = data if isinstance(data, list) else [data]
    if any(r.get("outcome") != "success" for r in records):
        dest = Path(task.record_dir) / f"{task.method}_{task.level}_{seed}.mcap"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(mcap), dest)
        for r in records:
            r["recording"] = str(dest)
    else:
        mcap.unlink(missing_ok=True)
    return records


def _runs(seeds: list[int]) -> list[tuple[int, int]]:
    """Contiguous (lo, hi) runs of sorted seeds."""
    out: list[tuple[int, int]] = []
    for s in sorted(seeds):
        if out and s == out[-1][1] + 1:
            out[-1] = (out[-1][0], s)
        else:
            out.append((s, s))
    return out
