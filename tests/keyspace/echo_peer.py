"""A peer process for the two-process tests: subscribes to /echo_in/<i> for each type given
on the command line, republishes every decoded message on /echo_out/<i>, and reports its
subscriptions' statistics and the metadata of the last message as JSON on /echo/stats.
Runs until its stdin closes."""

from __future__ import annotations

import json
import sys
import threading
import time

from keyspace import msgs
from keyspace.node import Node


def main() -> int:
    typenames = sys.argv[1:]
    with Node("echo_peer", "/test") as node:
        stats = node.create_publisher("/echo/stats", "std_msgs/msg/String")
        subs, infos = [], {}
        for i, t in enumerate(typenames):
            out = node.create_publisher(f"/echo_out/t{i}", t)

            def on_msg(msg, info, out=out, i=i):
                infos[i] = {"sequence": info.sequence, "source_time_ns": info.source_time_ns,
                            "gid": info.publisher_gid.hex() if info.publisher_gid else None,
                            "key": info.key}
                out.publish(msg, info.source_time_ns)
            subs.append(node.create_subscription(f"/echo_in/t{i}", t, on_msg))
        done = threading.Event()
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
        print("ready", flush=True)
        while not done.is_set():
            report = {"subs": [s.stats() for s in subs], "infos": infos}
            stats.publish(msgs.string(json.dumps(report)))
            time.sleep(0.1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
