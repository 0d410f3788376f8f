"""Small builders shared by tests in several packages."""

from __future__ import annotations

import math
from pathlib import Path

from keyspace import msgs


def parking_task_msg(stamp_ns: int = 0):
    """icoil_msgs/ParkingTask for slot 5 of the 1:10 lot, as the twin publishes it."""
    P2 = msgs.T("geometry_msgs/msg/Pose2D")
    return msgs.T("icoil_msgs/msg/ParkingTask")(
        header=msgs.header(stamp_ns, "odom"), goal=P2(x=0.25, y=-0.67, theta=math.pi / 2),
        slot_center=P2(x=0.25, y=-0.425, theta=math.pi / 2), slot_width_m=0.5, slot_depth_m=0.75,
        bounds_x_min=-2.5, bounds_x_max=2.5, bounds_y_min=-0.8, bounds_y_max=1.8)


def tiny_il_checkpoint(path: Path, state: bool = False) -> Path:
    """A small, seeded, untrained IL network saved as a checkpoint (fast to load and run);
    ``state``: with the state features of icoil.il.state beside the image."""
    import torch

    from icoil.il.actions import ActionTable
    from icoil.il.model import ILNet, ILNetConfig, InputSpec, save_checkpoint
    from icoil.il.state import STATE_FEATURES

    torch.manual_seed(0)
    net = ILNet(ILNetConfig(input=InputSpec(height_px=64, width_px=64), conv_channels=(4, 8, 8),
                            fc_features=(16, 16, 16), state_features=STATE_FEATURES if state else (),
                            state_width=8))
    return save_checkpoint(path, net, ActionTable())
