"""A bridge core whose ``<ns>/can/rx`` frames carry the very clock the core was given, so that
:mod:`replay.canreplay` reproduces its odometry exactly.

:class:`vehicle_bridge.node.TappedBridgeCore` stamps each received frame with the wall clock
when the core got it; the core itself integrates odometry on the runner's clock shifted by
the frame's bus timestamp. The two differ by the receive latency (up to milliseconds when
the runner wakes late), so a replay from those stamps matches the pose only to about a
millimetre. This tap stamps a frame with the core's own ``now_ns`` moved onto the wall clock
by one fixed offset (taken once, at construction), so step lengths are the same to the
nanosecond. (The same one-line change in ``TappedBridgeCore.on_can_frame`` would make every
``icoil bridge --publish-frames`` recording replay exactly.)
"""

from __future__ import annotations

import time

from vehicle_bridge.bridge import BridgeConfig, BridgeCore
from vehicle_bridge.node import TappedBridgeCore


class BusTimeTappedBridgeCore(TappedBridgeCore):
    """A TappedBridgeCore whose RX stamps are the core's clock (runner clock
    ``time.monotonic_ns`` by default) plus a fixed offset to the wall clock, in ns."""

    def __init__(self, config: BridgeConfig | None = None, maxlen: int = 4096,
                 clock_offset_ns: int | None = None) -> None:
        super().__init__(config, maxlen)
        self.clock_offset_ns = (time.time_ns() - time.monotonic_ns() if clock_offset_ns is None
                                else clock_offset_ns)

    def on_can_frame(self, now_ns: int, arbitration_id: int, data: bytes) -> None:
        self.rx_tap.append((now_ns + self.clock_offset_ns, arbitration_id, bytes(data)))
        BridgeCore.on_can_frame(self, now_ns, arbitration_id, data)
