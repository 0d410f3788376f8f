"""A controller stand-in for tests: publishes a constant command on <ns>/control/cmd at 50 Hz
until killed (run as a subprocess: ``python -m tests.vehicle_bridge.cmd_peer /car 0.4``)."""

from __future__ import annotations

import sys
import time

from keyspace import msgs, topics
from keyspace.node import Node


def main() -> None:
    ns, throttle = sys.argv[1], float(sys.argv[2])
    with Node("cmd_peer", ns) as node:
        pub = node.create_publisher(topics.CONTROL_CMD.resolve(ns), topics.CONTROL_CMD.typename)
        print("ready", flush=True)
        while True:
            pub.publish(msgs.vehicle_control(time.time_ns(), throttle=throttle, steer=0.0))
            time.sleep(0.02)


if __name__ == "__main__":
    main()
