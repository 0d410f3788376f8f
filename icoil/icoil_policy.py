"""iCOIL: IL and CO integrated by the hybrid scenario analysis (the paper's Eq. 1).

Every frame IL runs (HSA's uncertainty U_i needs its output distribution) and so does CO:
measured at a median 2.7 ms here, CO is cheap enough to run always, which keeps its plan and
warm start current, so a switch to CO acts at once instead of after a cold solve. HSA then
picks the mode: IL when U_i / C_i <= lambda, else CO, with a guard of 20 frames after a switch.
The command of the chosen mode is executed; the other is only computed. One addition to the
paper (icoil/shield.py, docs/hsa.md): an IL command is rolled out for 1 s first, and if it
would bring the car closer than 2 cm to a box or out of the lot, CO's command is executed for
that frame instead (``shielded`` counts them; ``shield=None`` gives the paper's rule alone).

The thresholds come from ``icoil/config/icoil.toml`` (written by ``icoil calibrate`` from
validation seeds), overridable with ``--hsa-config FILE``.
"""

from __future__ import annotations

import logging
import math
import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np

from icoil.co.geometry import boxes_to_rows, box_distance
from icoil.co.node import COPolicy
from icoil.controller_node import Decision, Frame
from icoil.hsa import HSAConfig, HybridScenarioAnalyzer, Mode
from icoil.shield import ShieldConfig, check_command

log = logging.getLogger(__name__)

DEFAULT_HSA_CONFIG = Path(__file__).parent / "config" / "icoil.toml"
MODE_IL, MODE_CO = 0, 1


def load_hsa_config(path: str | Path | None = None, **overrides) -> HSAConfig:
    """HSAConfig from the ``[hsa]`` table of a TOML file (unknown keys are an error)."""
    path = Path(path) if path else DEFAULT_HSA_CONFIG
    values: dict = {}
    if path.exists():
        values = dict(tomllib.loads(path.read_text()).get("hsa", {}))
    elif path != DEFAULT_HSA_CONFIG:
        raise FileNotFoundError(f"HSA config {path} does not exist")
    values.update(overrides)
    known = {f.name for f in fields(HSAConfig)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"{path}: unknown [hsa] keys {sorted(unknown)}")
    if "initial_mode" in values and isinstance(values["initial_mode"], str):
        values["initial_mode"] = Mode[values["initial_mode"].upper()]
    return HSAConfig(**values)


def obstacle_distances(frame: Frame) -> np.ndarray:
    """D_{i,k}: distance (m) from the ego's rear-axle point to each obstacle box (0 inside)."""
    if not frame.boxes:
        return np.zeros(0)
    x, y = frame.ego[0], frame.ego[1]
    return np.asarray(box_distance(np.array([x]), np.array([y]), boxes_to_rows(frame.boxes)))[0]


class ICOILPolicy:
    """IL + CO + HSA as one :class:`~icoil.controller_node.Policy`."""

    needs_bev = True

    def __init__(self, model_path=None, hsa: HSAConfig | None = None, co: COPolicy | None = None,
                 shield: ShieldConfig | None = ShieldConfig()):
        from icoil.il.node import ILControllerPolicy

        self.shield = shield
        self.shielded = 0

        self.il = ILControllerPolicy(model_path)
        self.co = co or COPolicy()
        m = self.il.il.action_table.num_classes
        cfg = hsa or load_hsa_config()
        if cfg.num_classes != m:
            from dataclasses import replace
            cfg = replace(cfg, num_classes=m)
        self.hsa = HybridScenarioAnalyzer(cfg)

    def attach(self, node, namespace: str) -> None:
        self.il.attach(node, namespace)

    def reset(self) -> None:
        self.il.reset()
        self.co.reset()
        self.hsa.reset()

    def counters(self) -> dict[str, int]:
        return {**self.co.counters(), **self.il.counters(), "shielded_il_frames": self.shielded}

    def command_sent(self, stamp_ns: int, command, latency_ns: int) -> None:
        self.co.command_sent(stamp_ns, command, latency_ns)
        self.il.command_sent(stamp_ns, command, latency_ns)  # (the gear of IL's state, whoever decided)

    def decide(self, frame: Frame) -> Decision:
        d_il = self.il.decide(frame)
        probs = d_il.extra.get("probabilities")  # None without a BEV: HSA counts it as maximal uncertainty
        st = self.hsa.update(probs if probs is not None else [], obstacle_distances(frame))
        d_co = self.co.decide(frame)
        use_il = st.mode == Mode.IL and d_il.mode == MODE_IL
        note = ""
        if use_il and self.shield is not None and frame.task is not None:
            verdict = check_command(frame.ego, d_il.command, frame.boxes, frame.task.lot, self.shield)
            if not verdict.safe:
                use_il, self.shielded = False, self.shielded + 1
                note = f" (shield: IL's command would leave {verdict.clearance_m * 100:+.1f} cm)"
        chosen = d_il if use_il else d_co
        # CO predicts from what went out
        self.co.controller.record_sent(frame.stamp_ns, chosen.command, frame.latency_ns)
        f = lambda v: float(v) if v is not None and math.isfinite(v) else 0.0  # noqa: E731
        return Decision(
            command=chosen.command, mode=MODE_IL if use_il else MODE_CO,
            detail=f"{'IL' if use_il else 'CO'}: {chosen.detail}{note}",
            il_time_s=d_il.il_time_s, co_time_s=d_co.co_time_s, uncertainty=f(st.uncertainty),
            complexity=f(st.complexity), ratio=f(st.ratio), lambda_threshold=f(st.lambda_),
            guard_frames_left=st.guard_frames_left, entropy=f(st.omega), path=d_co.path,
            extra={"switched": st.switched, "shielded": bool(note)})
