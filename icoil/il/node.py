"""IL as a controller policy on the key space (``icoil drive --mode il [--model PATH]``).

:class:`ILControllerPolicy` plugs into :class:`icoil.controller_node.ControllerNode`
(``needs_bev = True``): each frame's BEV image (``<ns>/bev/image``, sensor_msgs/Image rgb8 or
bgr8 from ``icoil perceive``, 160 x 160) is resized with
:func:`icoil.perception.bev.to_il_input` to the model's input (64 x 64), classified by
:class:`icoil.il.infer.ILPolicy` (batch 1, one thread), and the argmax class becomes the
command. The full probability vector goes out on ``<ns>/il/probabilities``
(std_msgs/Float32MultiArray, one dimension labelled ``action`` of size M; the publication's
source time in the attachment is the frame's stamp, as for every controller output), which
HSA consumes.

A model with state features (:mod:`icoil.il.state`, beyond the paper) is also given the goal
in the ego frame (from the frame's odometry and parking task), the odometry's speed and the
gear of the last moving command sent (:meth:`ILControllerPolicy.command_sent`, which the
controller node and ``icoil resim`` call for every command that goes out, whoever decided it).

The model is loaded in the constructor, before any session opens: a missing or incompatible
checkpoint raises :class:`~icoil.il.errors.ModelNotFoundError` /
:class:`~icoil.il.errors.IncompatibleModelError` at start-up. ``attach(node, namespace)``
creates the probabilities publisher once the controller's Node exists. A frame without a BEV,
or with an image that cannot be read, brakes (``MODE_STOP``) and is counted; nothing raises
out of :meth:`decide`.
"""

from __future__ import annotations

import gc
import logging
import os
import time

import numpy as np

from icoil.co.lowlevel import BRAKE, Command
from icoil.controller_node import Decision, Frame
from icoil.hsa import entropy
from icoil.il.infer import DEFAULT_VARIANT, ILPolicy
from icoil.il.model import load_checkpoint
from icoil.il.state import GearMemory, il_state

__all__ = ["ILControllerPolicy", "MODE_IL", "MODE_STOP", "probabilities_msg", "bev_from_msg"]

log = logging.getLogger(__name__)

MODE_IL, MODE_STOP = 0, 2


def probabilities_msg(probabilities: np.ndarray):
    """std_msgs/Float32MultiArray of the M class probabilities (one dimension, label ``action``)."""
    from keyspace.msgs import T

    p = np.asarray(probabilities, dtype=np.float32).ravel()
    layout = T("std_msgs/msg/MultiArrayLayout")(
        dim=[T("std_msgs/msg/MultiArrayDimension")(label="action", size=int(p.size), stride=int(p.size))],
        data_offset=0)
    return T("std_msgs/msg/Float32MultiArray")(layout=layout, data=p)


def bev_from_msg(msg) -> np.ndarray:
    """sensor_msgs/Image (rgb8 or bgr8) -> H x W x 3 uint8 RGB; ValueError otherwise."""
    from keyspace.msgs import image_array

    img = image_array(msg)
    if msg.encoding == "bgr8":
        return np.ascontiguousarray(img[..., ::-1])
    if msg.encoding != "rgb8":
        raise ValueError(f"BEV encoding {msg.encoding!r}, want rgb8 or bgr8")
    return img


class ILControllerPolicy:
    """The IL network as a :class:`~icoil.controller_node.Policy`: BEV in, command out."""

    needs_bev = True

    def __init__(self, model_path: str | os.PathLike | None = None, *, variant: str = DEFAULT_VARIANT,
                 num_threads: int | None = 1, freeze_gc: bool = True) -> None:
        self.checkpoint = load_checkpoint(model_path)  # raises at start-up when missing/incompatible
        self.il = ILPolicy(self.checkpoint, variant=variant, num_threads=num_threads)
        if freeze_gc:
            # Everything alive now (torch, the model, the modules: ~10^5 objects) moves to the
            # permanent generation, so a later full collection no longer walks it inside a frame.
            gc.collect()
            gc.freeze()
        self.size_px = self.il.spec.height_px
        if self.il.spec.width_px != self.size_px or self.il.spec.channels != 3:
            from icoil.il.errors import IncompatibleModelError

            raise IncompatibleModelError(f"{self.checkpoint.path}: IL node needs a square RGB input, model takes "
                                         f"{self.il.spec.hwc}")
        self._pub = None
        self._pub_node = None
        self.gear = GearMemory(self.il.action_table)
        self.no_bev = 0
        self.bad_bev = 0
        self.bad_state = 0
        self.infer_times: list[float] = []
        self.last_probabilities: np.ndarray | None = None

    def attach(self, node, namespace: str) -> None:
        """Create the ``<ns>/il/probabilities`` publisher on the controller's Node (once per node)."""
        from keyspace import topics

        if self._pub is not None and self._pub_node is node:
            return
        self._pub_node = node
        self._pub = node.create_publisher(topics.IL_PROBABILITIES.resolve(namespace),
                                          topics.IL_PROBABILITIES.typename)

    def reset(self) -> None:
        self.last_probabilities = None
        self.gear.reset()

    def counters(self) -> dict[str, int]:
        """Frames braked for want of input (reported on /diagnostics by the controller node)."""
        return {"il_no_bev_frames": self.no_bev, "il_bad_bev_frames": self.bad_bev,
                "il_bad_state_frames": self.bad_state}

    def command_sent(self, stamp_ns: int, command, latency_ns: int = 0) -> None:
        """A command went out for frame ``stamp_ns`` (the node's or resim's call): its gear is the state's."""
        self.gear.sent(float(command.throttle), float(command.brake), bool(command.reverse),
                       bool(command.hand_brake))

    def state_of(self, frame: Frame) -> np.ndarray | None:
        """The model's state vector for ``frame`` (None for an image-only model); ValueError when
        the frame has no task or a non-finite pose."""
        if not self.il.state_dim:
            return None
        if frame.task is None:
            raise ValueError("no parking task: the IL state needs the goal")
        x, y, yaw, v = (float(c) for c in frame.ego[:4])
        g = frame.task.goal
        return il_state(x, y, yaw, v, float(g.x), float(g.y), float(g.yaw), self.gear.gear)

    def decide_image(self, bev_rgb: np.ndarray, stamp_ns: int = 0, state: np.ndarray | None = None,
                     started_s: float | None = None) -> Decision:
        """Decide on a BEV image (H x W x 3 uint8 RGB, any size: resized to the model's input) and,
        for a model with state features, the frame's state vector (:meth:`state_of`).
        ``il_time_s`` counts from ``started_s`` (``time.perf_counter``; default: now)."""
        from icoil.perception.bev import to_il_input

        t0 = time.perf_counter() if started_s is None else started_s
        x = bev_rgb if bev_rgb.shape[:2] == (self.size_px, self.size_px) else to_il_input(bev_rgb, self.size_px)
        pred = self.il.predict(np.ascontiguousarray(x, dtype=np.uint8), state)
        elapsed = time.perf_counter() - t0
        self.infer_times.append(elapsed)
        del self.infer_times[:-1000]
        self.last_probabilities = pred.probabilities
        if self._pub is not None:
            self._pub.publish(probabilities_msg(pred.probabilities), stamp_ns or None)
        c = pred.command
        cmd = Command(throttle=float(c.throttle), steer=float(c.steer), brake=float(c.brake),
                      hand_brake=bool(c.hand_brake), reverse=bool(c.reverse))
        h = entropy(pred.probabilities)
        label = self.il.action_table.label(pred.action_index)
        return Decision(command=cmd, mode=MODE_IL, detail=f"il {label} p={pred.probabilities[pred.action_index]:.2f}",
                        il_time_s=elapsed, entropy=h, uncertainty=h,
                        extra={"action": pred.action_index, "probabilities": pred.probabilities})

    def decide(self, frame: Frame) -> Decision:
        """The node's whole IL step (``il_time_s`` counts all of it): the BEV message decoded,
        the state made, resized, classified, the probabilities published."""
        t0 = time.perf_counter()
        if frame.bev is None:
            self.no_bev += 1
            return Decision(command=BRAKE, mode=MODE_STOP, detail="no BEV image yet")
        try:
            img = bev_from_msg(frame.bev)
            if img.ndim != 3 or img.shape[2] != 3 or min(img.shape[:2]) < self.size_px // 4:
                raise ValueError(f"BEV of shape {img.shape}")
        except ValueError as exc:
            self.bad_bev += 1
            log.warning("bad BEV image (%d so far): %s", self.bad_bev, exc)
            return Decision(command=BRAKE, mode=MODE_STOP, detail=f"bad BEV: {exc}")
        try:
            state = self.state_of(frame)
        except ValueError as exc:
            self.bad_state += 1
            log.warning("no IL state (%d so far): %s", self.bad_state, exc)
            return Decision(command=BRAKE, mode=MODE_STOP, detail=f"bad IL state: {exc}")
        return self.decide_image(img, frame.stamp_ns, state, started_s=t0)
