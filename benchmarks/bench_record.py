"""Recorder benchmark: the demo's topic mix into MCAP at increasing frame rates.

    python benchmarks/bench_record.py [--seconds 4] [--rates 20 40 80 160 320]

Per frame: 4 camera images 160x120 rgb8 + odom + boxes + command + status (8 messages,
about 231 KB). A publisher process sends frames at each rate for ``--seconds`` through an
embedded router; this process records them with :class:`replay.record.Recorder` (zstd
chunks) and reports messages/s, MB/s (payload) and drops (sequence gaps + queue overflow)
as seen by the recorder, plus the frame rate the publisher actually achieved. The highest
rate with zero drops is the sustained figure. Prints the machine first.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from keyspace.node import Node  # noqa: E402
from keyspace.session import EmbeddedRouter, SessionConfig  # noqa: E402
from keyspace.types import serialize  # noqa: E402


def machine() -> str:
    from importlib.metadata import version
    return (f"{platform.platform()} | {platform.processor() or platform.machine()} | "
            f"{os.cpu_count()} cpus | Python {platform.python_version()} | "
            f"eclipse-zenoh {version('eclipse-zenoh')} | mcap {version('mcap')}")


def _mix():
    from tests.replay.traffic import frame_messages, topic_mix
    return frame_messages, topic_mix


def publisher(endpoint: str, rate_hz: float, seconds: float) -> int:
    """Child process: publish pre-serialized frames at ``rate_hz``; prints frames sent and s."""
    frame_messages, topic_mix = _mix()
    frames = [{t: serialize(m) for t, m in frame_messages(i, i).items()} for i in range(8)]
    with Node("bench_pub", config=SessionConfig(connect=(endpoint,))) as node:
        pubs = {t: node.create_publisher(t, ty, q) for t, ty, q in topic_mix()}
        time.sleep(1.0)
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < seconds:
            now = time.time_ns()
            for topic, data in frames[n % len(frames)].items():
                pubs[topic].publish_cdr(data, source_time_ns=now)
            n += 1
            sleep = t0 + n * period - time.monotonic()
            if sleep > 0:
                time.sleep(sleep)
        elapsed = time.monotonic() - t0
        time.sleep(0.5)
    print(f"{n} {elapsed:.3f}", flush=True)
    return 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    from replay.record import Recorder

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--rates", type=float, nargs="+", default=[20, 40, 80, 160, 320])
    p.add_argument("--publisher", nargs=3, metavar=("ENDPOINT", "RATE", "SECONDS"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.publisher:
        return publisher(args.publisher[0], float(args.publisher[1]), float(args.publisher[2]))
    print(f"machine: {machine()}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    best = None
    with EmbeddedRouter(listen=(endpoint,)), tempfile.TemporaryDirectory() as tmp, \
            Node("bench_rec", config=SessionConfig(connect=(endpoint,))) as node:
        print(f"{'frame Hz':>8} {'achieved':>8} {'msgs/s':>8} {'MB/s':>7} {'drops':>6} {'file MB':>8}")
        for rate in args.rates:
            path = os.path.join(tmp, f"bench_{int(rate)}.mcap")
            with Recorder(node.session, path, domain_id=node.domain_id) as rec:
                time.sleep(0.3)
                proc = subprocess.run([sys.executable, __file__, "--publisher", endpoint, str(rate),
                                       str(args.seconds)], capture_output=True, text=True, timeout=120)
                if proc.returncode != 0:
                    print(proc.stderr, file=sys.stderr)
                    return 1
                frames, elapsed = proc.stdout.split()
                frames, elapsed = int(frames), float(elapsed)
                deadline = time.monotonic() + 10
                while rec.message_count + rec.total_drops() < frames * 8 and time.monotonic() < deadline:
                    time.sleep(0.05)
            stats = rec.stats()
            count = sum(s.count for s in stats)
            mbytes = sum(s.bytes for s in stats) / 1e6
            lost = frames * 8 - count  # everything the publisher sent and the file lacks
            drops = max(lost, rec.total_drops())
            print(f"{rate:>8.0f} {frames / elapsed:>8.1f} {count / elapsed:>8.0f} {mbytes / elapsed:>7.1f} "
                  f"{drops:>6} {os.path.getsize(path) / 1e6:>8.1f}", flush=True)
            if drops:
                where = ", ".join(f"{st.topic}: {st.drops} gaps + {st.overflow} overflow"
                                  for st in stats if st.drops or st.overflow)
                print(f"{'':>8} lost {lost}; {where or 'none between samples (so at the start or end)'}; "
                      + ", ".join(f"{st.topic} {st.count}/{frames}" for st in stats if st.count < frames))
            if drops == 0:
                best = (frames / elapsed, count / elapsed, mbytes / elapsed)
    if best:
        print(f"sustained with zero drops: {best[0]:.0f} frames/s = {best[1]:.0f} msgs/s, "
              f"{best[2]:.1f} MB/s of payload")
    return 0


if __name__ == "__main__":
    sys.exit(main())
