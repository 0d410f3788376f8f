"""``icoil inspect --plot``: a picture of a run from the recording alone (matplotlib Agg).

Panels: the trajectory x/y of ``<ns>/odom`` in the odom frame (m); the commands of
``<ns>/control/cmd`` over time (throttle, steer, brake, reverse); and, when recorded, the
controller mode and U_i (uncertainty), C_i, the ratio and lambda from ``<ns>/icoil/status``.
Time axes are seconds of log time since the first message.
"""

from __future__ import annotations

import logging
import os
from collections import defaultdict

from keyspace.msgs import odometry_state

from .reader import Recording

log = logging.getLogger(__name__)

ODOM_TYPE = "nav_msgs/msg/Odometry"
CMD_TYPE = "carla_msgs/msg/CarlaEgoVehicleControl"
STATUS_TYPE = "icoil_msgs/msg/ControllerStatus"
_WANTED = (ODOM_TYPE, CMD_TYPE, STATUS_TYPE)


def collect(rec: Recording, namespace: str | None = None) -> dict[str, dict[str, list]]:
    """Series per kind (``odom``, ``cmd``, ``status``): lists of floats keyed by field,
    with ``t`` in seconds. ``namespace`` picks one vehicle (default: the first odom topic's)."""
    topics = rec.topics()
    by_type = defaultdict(list)
    for name, info in sorted(topics.items()):
        by_type[info.typename].append(name)
    if namespace is None:
        namespace = ""
        for name in by_type[ODOM_TYPE] + by_type[CMD_TYPE]:
            for suffix in ("/odom", "/control/cmd"):
                if name.endswith(suffix):
                    namespace = name[: -len(suffix)]
                    break
            if namespace:
                break
    ns = namespace.rstrip("/")
    wanted = {f"{ns}/odom": "odom", f"{ns}/control/cmd": "cmd", f"{ns}/icoil/status": "status"}
    out: dict[str, dict[str, list]] = {k: defaultdict(list) for k in ("odom", "cmd", "status")}
    range_ns = rec.time_range_ns()
    t0 = range_ns[0] if range_ns else 0
    for m in rec.decoded(topics=[t for t in wanted if t in topics]):
        kind = wanted.get(m.topic)
        if kind is None:
            continue
        s = out[kind]
        s["t"].append((m.log_time_ns - t0) / 1e9)
        msg = m.msg
        if kind == "odom":
            x, y, yaw, v, _ = odometry_state(msg)
            s["x"].append(x), s["y"].append(y), s["yaw"].append(yaw), s["v"].append(v)
        elif kind == "cmd":
            for f in ("throttle", "steer", "brake"):
                s[f].append(float(getattr(msg, f)))
            s["reverse"].append(1.0 if msg.reverse else 0.0)
        else:
            for f in ("mode", "uncertainty", "complexity", "ratio", "lambda_threshold"):
                s[f].append(float(getattr(msg, f)))
    return {k: dict(v) for k, v in out.items()}


def plot_run(rec: Recording, out_png: str | os.PathLike, namespace: str | None = None) -> dict[str, int]:
    """Write the PNG; returns how many samples each panel drew."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = collect(rec, namespace)
    has_status = bool(data["status"].get("t"))
    fig, axes = plt.subplots(3 if has_status else 2, 1, figsize=(9, 11 if has_status else 8),
                             gridspec_kw={"height_ratios": [2, 1, 1] if has_status else [2, 1]})
    ax = axes[0]
    od = data["odom"]
    if od.get("x"):
        ax.plot(od["x"], od["y"], "-", lw=1.5, label="base_link")
        ax.plot(od["x"][0], od["y"][0], "go", label="start")
        ax.plot(od["x"][-1], od["y"][-1], "rs", label="end")
        ax.legend(loc="best")
    else:
        ax.text(0.5, 0.5, "no odometry recorded", ha="center", transform=ax.transAxes)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m, odom)"), ax.set_ylabel("y (m, odom)")
    ax.set_title(f"{os.path.basename(str(rec.path))}: trajectory" + ("" if rec.complete else " (unfinished file)"))
    ax.grid(True, alpha=0.3)
    ax = axes[1]
    cmd = data["cmd"]
    for f in ("throttle", "steer", "brake", "reverse"):
        if cmd.get(f):
            ax.step(cmd["t"], cmd[f], where="post", label=f)
    ax.set_ylim(-1.1, 1.1), ax.set_xlabel("time (s)"), ax.set_ylabel("command")
    ax.grid(True, alpha=0.3)
    if cmd.get("t"):
        ax.legend(loc="upper right", ncol=4)
    if has_status:
        ax = axes[2]
        st = data["status"]
        ax.step(st["t"], st["mode"], where="post", label="mode (0 IL, 1 CO, 2 stop)", color="k")
        ax2 = ax.twinx()
        ax2.plot(st["t"], st["uncertainty"], label="U_i", color="tab:orange")
        ax2.plot(st["t"], st["ratio"], label="U_i / C_i", color="tab:purple")
        ax2.plot(st["t"], st["lambda_threshold"], "--", label="lambda", color="tab:gray")
        ax.set_xlabel("time (s)"), ax.set_ylabel("mode"), ax2.set_ylabel("U_i, ratio")
        ax.legend(loc="upper left"), ax2.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return {k: len(v.get("t", [])) for k, v in data.items()}
