"""LoopProbe: where a HIL run's loop latency goes, seen from the host's key space.

Pure core: feed it the host's receive times (ns, one monotonic clock) of four topics and it
pairs each message with the newest unpaired one of the hop before it:

    plant/state (twin, host) --uplink--> odom (bridge, guest) --controller--> control/cmd
    (host) --downlink--> plant/actuation (ECU, guest)

``loop`` is plant/state -> the actuation of the command that answered it: the time the twin's
car waits, past the frame it reported, for the answer (the twin applies it at its next frame
start, every 50 ms). Every hop is paired at most once, so republished actuations or odometry
without a new state are not counted.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

HOPS = ("uplink", "controller", "downlink", "loop")


@dataclass
class LoopProbe:
    """Latency samples per hop (ms); see the module docstring."""

    samples: dict[str, list[float]] = field(default_factory=lambda: {h: [] for h in HOPS})
    _state: int | None = None
    _odom: tuple[int, int] | None = None   # (receive ns, the state's ns it answers)
    _cmd: tuple[int, int] | None = None

    def on_state(self, t_ns: int) -> None:
        self._state = t_ns

    def on_odom(self, t_ns: int) -> None:
        if self._state is not None:
            self.samples["uplink"].append((t_ns - self._state) / 1e6)
            self._odom, self._state = (t_ns, self._state), None

    def on_cmd(self, t_ns: int) -> None:
        if self._odom is not None:
            self.samples["controller"].append((t_ns - self._odom[0]) / 1e6)
            self._cmd, self._odom = (t_ns, self._odom[1]), None

    def on_actuation(self, t_ns: int) -> None:
        if self._cmd is not None:
            self.samples["downlink"].append((t_ns - self._cmd[0]) / 1e6)
            self.samples["loop"].append((t_ns - self._cmd[1]) / 1e6)
            self._cmd = None

    def summary(self) -> dict[str, dict[str, float]]:
        """Per hop: n, p50, p90, max (ms), rounded."""
        out = {}
        for hop, vals in self.samples.items():
            if not vals:
                continue
            q = statistics.quantiles(vals, n=10) if len(vals) > 1 else [vals[0]] * 9
            out[hop] = {"n": len(vals), "p50": round(statistics.median(vals), 1), "p90": round(q[8], 1),
                        "max": round(max(vals), 1)}
        return out
