"""Pictures of a run from its MCAP recording alone: the trajectory on the lot coloured by mode
(the paper's Fig. 6b) and U_i, the mode and the commands over time (its Fig. 7)."""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from keyspace import msgs, topics

log = logging.getLogger(__name__)

MODE_NAMES = {0: "IL", 1: "CO", 2: "stop"}
MODE_COLOURS = {0: "#e0a800", 1: "#d62728", 2: "#7f7f7f"}  # the paper: yellow IL, red CO


@dataclass
class RunSeries:
    """What the plots and the summary need, gathered in one pass over the recording."""

    odom: list[tuple[int, float, float, float, float]] = field(default_factory=list)  # stamp, x, y, yaw, v
    cmd: list[tuple[int, float, float, float, bool]] = field(default_factory=list)  # stamp, thr, steer, brake, rev
    status: dict[int, object] = field(default_factory=dict)  # stamp -> ControllerStatus
    boxes_first: list[tuple] = field(default_factory=list)
    tracks: dict[str, list[tuple[float, float]]] = field(default_factory=lambda: defaultdict(list))
    task: object = None
    path: list[tuple[float, float]] = field(default_factory=list)
    episode: object = None


def collect(recording_path: str | Path, namespace: str = topics.TWIN_NS) -> RunSeries:
    from replay import open_recording

    rec = open_recording(recording_path)
    want = {topics.ODOM.resolve(namespace): "odom", topics.CONTROL_CMD.resolve(namespace): "cmd",
            topics.ICOIL_STATUS.resolve(namespace): "status", topics.GT_DETECTIONS.resolve(namespace): "gt",
            topics.PARKING_TASK.resolve(namespace): "task", topics.PLAN.resolve(namespace): "path",
            topics.EPISODE_STATUS.resolve(namespace): "episode"}
    s = RunSeries()
    for m in rec.decoded(topics=list(want)):
        kind, msg = want[m.topic], m.msg
        if kind == "odom":
            x, y, yaw, v, _ = msgs.odometry_state(msg)
            s.odom.append((msgs.stamp_ns(msg.header), x, y, yaw, v))
        elif kind == "cmd":
            s.cmd.append((msgs.stamp_ns(msg.header), msg.throttle, msg.steer, msg.brake, msg.reverse))
        elif kind == "status":
            s.status[msgs.stamp_ns(msg.header)] = msg
        elif kind == "gt":
            boxes = [msgs.detection_box(d) for d in msg.detections]
            if not s.boxes_first:
                s.boxes_first = boxes
            for b in boxes:
                if b[5] == "pedestrian":
                    s.tracks[b[7]].append((b[0], b[1]))
        elif kind == "task" and s.task is None:
            s.task = msg
        elif kind == "path" and not s.path:
            s.path = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]
        elif kind == "episode":
            s.episode = msg
    return s


def _box_polygon(x, y, yaw, length, width):
    c, si = math.cos(yaw), math.sin(yaw)
    pts = [(length / 2, width / 2), (-length / 2, width / 2), (-length / 2, -width / 2), (length / 2, -width / 2)]
    return [(x + c * px - si * py, y + si * px + c * py) for px, py in pts]


def plot_trajectory(s: RunSeries, out_png: str | Path, title: str = "") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    fig, ax = plt.subplots(figsize=(9, 5))
    t = s.task
    if t is not None:
        ax.add_patch(Rectangle((t.bounds_x_min, t.bounds_y_min), t.bounds_x_max - t.bounds_x_min,
                               t.bounds_y_max - t.bounds_y_min, fill=False, lw=2, ec="#8c6d31"))
        w, d = t.slot_width_m, t.slot_depth_m
        x0 = t.slot_center.x - w / 2
        k0 = int(math.floor((x0 - t.bounds_x_min) / w + 1e-6))
        for k in range(-k0, int((t.bounds_x_max - x0) / w + 1e-6) + 1):
            xl = x0 + k * w
            ax.plot([xl, xl], [t.bounds_y_min, t.bounds_y_min + d], color="0.6", lw=1)
        ax.add_patch(Rectangle((x0, t.slot_center.y - d / 2), w, d, color="#2ca02c", alpha=0.2, label="goal slot"))
    for b in s.boxes_first:
        if b[5] == "parked_car":
            ax.add_patch(Polygon(_box_polygon(*b[:5]), color="#1f77b4", alpha=0.7))
    for i, (tid, pts) in enumerate(s.tracks.items()):
        p = np.array(pts)
        ax.plot(p[:, 0], p[:, 1], ":", color="#9467bd", lw=1.5, label="pedestrian paths" if i == 0 else None)
    if s.path:
        p = np.array(s.path)
        ax.plot(p[:, 0], p[:, 1], "--", color="0.3", lw=1, label="CO reference path")
    if s.odom:
        xy = np.array([(o[1], o[2]) for o in s.odom])
        modes = [getattr(s.status.get(o[0]), "mode", 2) for o in s.odom]
        for mode in sorted(set(modes)):
            pts = np.where(np.array(modes)[:-1] == mode)[0]
            for j, seg in enumerate(np.split(pts, np.where(np.diff(pts) != 1)[0] + 1)):
                if len(seg):
                    idx = np.append(seg, seg[-1] + 1)
                    ax.plot(xy[idx, 0], xy[idx, 1], color=MODE_COLOURS[mode], lw=2.5,
                            label=f"{MODE_NAMES[mode]} mode" if j == 0 else None)
        ax.plot(*xy[0], "o", color="k", label="start")
        ax.plot(*xy[-1], "s", color="k", label="end")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "parking run")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def plot_modes(s: RunSeries, out_png: str | Path, title: str = "") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t0 = s.cmd[0][0] if s.cmd else 0
    st = sorted(s.status.items())
    ts = np.array([(k - t0) / 1e9 for k, _ in st])
    if st:
        axes[0].plot(ts, [m.uncertainty for _, m in st], label="U_i (nats)")
        axes[0].plot(ts, [m.entropy for _, m in st], alpha=0.4, label="entropy ω_i")
        axes[0].set_ylabel("uncertainty")
        axes[0].legend(fontsize=8)
        axes[1].step(ts, [m.mode for _, m in st], where="post")
        axes[1].set_yticks(list(MODE_NAMES), [MODE_NAMES[k] for k in MODE_NAMES])
        axes[1].set_ylabel("mode")
    if s.cmd:
        tc = np.array([(c[0] - t0) / 1e9 for c in s.cmd])
        axes[2].plot(tc, [c[1] for c in s.cmd], label="throttle")
        axes[2].plot(tc, [c[2] for c in s.cmd], label="steer (>0 right)")
        axes[2].plot(tc, [c[3] for c in s.cmd], label="brake")
        axes[2].step(tc, [float(c[4]) for c in s.cmd], where="post", label="reverse")
        axes[2].legend(fontsize=8, ncol=4)
    axes[2].set_xlabel("sim time (s)")
    axes[2].set_ylabel("command")
    axes[0].set_title(title or "modes and commands")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def summarize(s: RunSeries) -> dict:
    """mode share over frames and the measured IL / CO frequencies (1 / the median compute time, p50)."""
    st = list(s.status.values())
    n = max(1, len(st))
    il = [m.il_solve_time_s for m in st if m.il_solve_time_s > 0]
    co = [m.co_solve_time_s for m in st if m.co_solve_time_s > 0]
    return {
        "frames": len(st),
        "mode_share": {"il": sum(m.mode == 0 for m in st) / n, "co": sum(m.mode == 1 for m in st) / n},
        "il_hz": 1.0 / float(np.median(il)) if il else None,
        "co_hz": 1.0 / float(np.median(co)) if co else None,
        "co_solve_ms": {"p50": 1e3 * float(np.percentile(co, 50)), "p99": 1e3 * float(np.percentile(co, 99))}
        if co else None,
    }
