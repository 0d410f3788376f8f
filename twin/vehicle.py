"""The ego car: the drive command, the powertrain model (pure) and the PyBullet racecar body.

Command (CARLA's CarlaEgoVehicleControl): throttle [0,1], steer [-1,1] (> 0 turns RIGHT),
brake [0,1], hand_brake, reverse. The bicycle steering angle in our CCW-positive frame is
``delta = -steer * max_steer_rad``. The powertrain turns the command into a signed target
speed (m/s, + forward) with acceleration limits, and a rate-limited steering angle (rad).
"""

from __future__ import annotations

import atexit
import logging
import math
import shutil
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import pybullet as pb
import pybullet_data

from twin.config import VehicleConfig
from twin.errors import InvalidCommandError

__all__ = ["DriveCommand", "Powertrain", "ackermann", "EgoCar", "FORWARD", "REVERSE", "racecar_urdf_path"]

log = logging.getLogger(__name__)

FORWARD = 1
REVERSE = -1

# Joint indices of racecar.urdf (DESIGN.md section 8).
REAR_LEFT, REAR_RIGHT = 2, 3
HINGE_LEFT, HINGE_RIGHT = 4, 6
FRONT_LEFT, FRONT_RIGHT = 5, 7


def _check_unit(name: str, value: object, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise InvalidCommandError(f"{name} must be a number, got {type(value).__name__}")
    x = float(value)  # type: ignore[arg-type]
    if not math.isfinite(x):
        raise InvalidCommandError(f"{name} must be finite, got {x}")
    if not low <= x <= high:
        raise InvalidCommandError(f"{name} = {x} outside [{low}, {high}]")
    return x


@dataclass(frozen=True, kw_only=True)
class DriveCommand:
    """The paper's action vector. Construction validates: NaN/inf, out of range or wrong types
    raise :class:`InvalidCommandError`."""

    throttle: float = 0.0
    steer: float = 0.0
    brake: float = 0.0
    hand_brake: bool = False
    reverse: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "throttle", _check_unit("throttle", self.throttle, 0.0, 1.0))
        object.__setattr__(self, "steer", _check_unit("steer", self.steer, -1.0, 1.0))
        object.__setattr__(self, "brake", _check_unit("brake", self.brake, 0.0, 1.0))
        for name in ("hand_brake", "reverse"):
            v = getattr(self, name)
            if type(v).__name__ not in ("bool", "bool_"):
                raise InvalidCommandError(f"{name} must be a bool, got {type(v).__name__}")
            object.__setattr__(self, name, bool(v))


def _toward(x: float, target: float, max_delta: float) -> float:
    if x < target:
        return min(target, x + max_delta)
    return max(target, x - max_delta)


class Powertrain:
    """Command -> (signed speed m/s, bicycle steer rad, gear), stepped at the control rate.

    Rules (shared with the controller's low-level mapping): brake b decelerates toward 0 at
    b * brake_decel and overrides throttle; hand_brake decelerates at hand_brake_decel and holds;
    throttle 0 and no brake coasts at coast_decel; otherwise the speed follows
    ``gear * throttle * max_speed`` at most ``accel`` per second. The gear follows ``reverse``
    only when |v| < gear_switch_speed; else the car brakes at brake_decel until then.
    """

    def __init__(self, cfg: VehicleConfig) -> None:
        self.cfg = cfg
        self.speed_mps = 0.0
        self.steer_rad = 0.0
        self.gear = FORWARD

    def reset(self) -> None:
        self.speed_mps, self.steer_rad, self.gear = 0.0, 0.0, FORWARD

    def step(self, cmd: DriveCommand, dt_s: float) -> None:
        c = self.cfg
        v = self.speed_mps
        want = REVERSE if cmd.reverse else FORWARD
        if want != self.gear and abs(v) < c.gear_switch_speed_mps:
            self.gear = want
        if cmd.hand_brake:
            v = _toward(v, 0.0, c.hand_brake_decel_mps2 * dt_s)
        elif want != self.gear:
            v = _toward(v, 0.0, c.brake_decel_mps2 * dt_s)
        elif cmd.brake > 0.0:
            v = _toward(v, 0.0, cmd.brake * c.brake_decel_mps2 * dt_s)
        elif cmd.throttle > 0.0:
            v = _toward(v, self.gear * cmd.throttle * c.max_speed_mps, c.accel_mps2 * dt_s)
        else:
            v = _toward(v, 0.0, c.coast_decel_mps2 * dt_s)
        self.speed_mps = v
        target = -cmd.steer * c.max_steer_rad
        self.steer_rad = _toward(self.steer_rad, target, c.steer_rate_radps * dt_s)


def ackermann(delta_rad: float, speed_mps: float, cfg: VehicleConfig) -> tuple[float, float, float, float]:
    """Bicycle (delta, v) -> (left hinge rad, right hinge rad, left rear m/s, right rear m/s).

    Both front wheels point at the same turn centre on the rear-axle line; each rear wheel
    runs at the speed of its own radius about that centre."""
    k = math.tan(delta_rad) / cfg.wheelbase_m  # curvature, 1/m, + = left
    h = 0.5 * cfg.track_m
    left = math.atan(cfg.wheelbase_m * k / (1.0 - k * h))
    right = math.atan(cfg.wheelbase_m * k / (1.0 + k * h))
    return left, right, speed_mps * (1.0 - k * h), speed_mps * (1.0 + k * h)


_URDF_CACHE: dict[str, Path] = {}


def racecar_urdf_path() -> Path:
    """The racecar URDF with the added chassis collision box, resolved to pybullet_data's
    meshes and written once per process into a temporary directory (removed at exit)."""
    if "path" not in _URDF_CACHE:
        template = resources.files("twin").joinpath("assets/racecar_collision.urdf.in").read_text()
        mesh_dir = Path(pybullet_data.getDataPath()) / "racecar" / "meshes"
        tmp = Path(tempfile.mkdtemp(prefix="icoil_twin_"))
        atexit.register(shutil.rmtree, tmp, True)
        path = tmp / "racecar_collision.urdf"
        path.write_text(template.replace("@MESH_DIR@", mesh_dir.as_posix()))
        _URDF_CACHE["path"] = path
    return _URDF_CACHE["path"]


class EgoCar:
    """The racecar body in one PyBullet client; pose set at base_link (rear-axle midpoint)."""

    def __init__(self, cid: int, cfg: VehicleConfig, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.cid, self.cfg = cid, cfg
        self.body = pb.loadURDF(str(racecar_urdf_path()), basePosition=(x_m, y_m, 0.0),
                                baseOrientation=pb.getQuaternionFromEuler((0, 0, yaw_rad)), physicsClientId=cid)
        for j in (FRONT_LEFT, FRONT_RIGHT):
            pb.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, targetVelocity=0, force=0,
                                     physicsClientId=cid)
        self.apply(0.0, 0.0)

    def apply(self, delta_rad: float, speed_mps: float) -> None:
        """Drive the joints for bicycle angle ``delta_rad`` and rear-axle speed ``speed_mps``."""
        c = self.cfg
        dl, dr, vl, vr = ackermann(delta_rad, speed_mps, c)
        pb.setJointMotorControlArray(self.body, [HINGE_LEFT, HINGE_RIGHT], pb.POSITION_CONTROL,
                                     targetPositions=[dl, dr], forces=[c.steer_max_force] * 2,
                                     physicsClientId=self.cid)
        r = c.wheel_radius_m
        pb.setJointMotorControlArray(self.body, [REAR_LEFT, REAR_RIGHT], pb.VELOCITY_CONTROL,
                                     targetVelocities=[vl / r, vr / r], forces=[c.drive_max_torque_nm] * 2,
                                     physicsClientId=self.cid)

    def place(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Teleport to a pose at rest (tests, placed-pose judging)."""
        pb.resetBasePositionAndOrientation(self.body, (x_m, y_m, 0.0), pb.getQuaternionFromEuler((0, 0, yaw_rad)),
                                           physicsClientId=self.cid)
        pb.resetBaseVelocity(self.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.cid)

    def raw_state(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(position, quaternion xyzw, linear velocity, angular velocity), world frame."""
        pos, quat = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        lin, ang = pb.getBaseVelocity(self.body, physicsClientId=self.cid)
        return pos, quat, lin, ang
