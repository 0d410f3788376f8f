"""Every parameter of the twin, in frozen keyword-only dataclasses with units in the names.

Frames: world/odom x east, y north, z up, yaw CCW from +x; base_link = rear-axle midpoint on
the ground. Load once at the edge (``TwinConfig.from_dict`` of a parsed TOML/YAML file, which
rejects unknown keys), then derive variants with ``dataclasses.replace`` or ``override``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from twin.errors import ConfigError

__all__ = [
    "LotConfig",
    "VehicleConfig",
    "CameraMount",
    "CameraConfig",
    "ScenarioConfig",
    "ImageNoiseConfig",
    "BoxNoiseConfig",
    "JudgeConfig",
    "PhysicsConfig",
    "TwinConfig",
]

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True, kw_only=True)
class LotConfig:
    """The 1:10 parking lot (metres, world frame). Slot i spans x in
    [slot_x0_m + i*slot_width_m, slot_x0_m + (i+1)*slot_width_m], y in
    [slot_y_min_m, slot_y_min_m + slot_depth_m]."""

    floor_x_min_m: float = -2.5
    floor_x_max_m: float = 2.5
    floor_y_min_m: float = -0.8
    floor_y_max_m: float = 1.8
    wall_thickness_m: float = 0.05
    wall_height_m: float = 0.10
    n_slots: int = 10
    slot_x0_m: float = -2.5
    slot_y_min_m: float = -0.8
    slot_width_m: float = 0.50
    slot_depth_m: float = 0.75
    line_width_m: float = 0.02
    line_height_m: float = 0.002
    goal_slot: int = 5
    goal_rear_gap_m: float = 0.08
    spawn_x_min_m: float = -2.0
    spawn_x_max_m: float = -0.6
    spawn_y_min_m: float = 0.65
    spawn_y_max_m: float = 1.25
    spawn_yaw_max_rad: float = 0.26
    close_x_min_m: float = -0.9
    close_x_max_m: float = -0.6
    remote_x_min_m: float = -2.0
    remote_x_max_m: float = -1.7
    mark_goal_slot: bool = True
    floor_rgba: RGBA = (0.30, 0.30, 0.33, 1.0)
    line_rgba: RGBA = (0.95, 0.95, 0.95, 1.0)
    wall_rgba: RGBA = (0.75, 0.55, 0.25, 1.0)
    goal_rgba: RGBA = (0.25, 0.45, 0.30, 1.0)


@dataclass(frozen=True, kw_only=True)
class VehicleConfig:
    """Geometry of the racecar (measured, see docs/twin.md) and the powertrain model."""

    wheelbase_m: float = 0.325
    track_m: float = 0.20
    wheel_radius_m: float = 0.05
    # Footprint box in base_link (x forward, y left): measured from the URDF's links.
    footprint_x_min_m: float = -0.05
    footprint_x_max_m: float = 0.41
    footprint_half_width_m: float = 0.145
    height_m: float = 0.175
    max_steer_rad: float = 0.5
    steer_rate_radps: float = 4.0
    max_speed_mps: float = 1.0
    accel_mps2: float = 1.5
    brake_decel_mps2: float = 3.0
    coast_decel_mps2: float = 0.5
    hand_brake_decel_mps2: float = 3.0
    gear_switch_speed_mps: float = 0.05
    drive_max_torque_nm: float = 5.0
    steer_max_force: float = 20.0
    command_timeout_s: float = 0.5  # no new command for this long -> full brake; <= 0 disables

    @property
    def footprint_length_m(self) -> float:
        return self.footprint_x_max_m - self.footprint_x_min_m

    @property
    def footprint_width_m(self) -> float:
        return 2.0 * self.footprint_half_width_m


@dataclass(frozen=True, kw_only=True)
class CameraMount:
    """A camera on the car: position in base_link (m), yaw (rad, CCW from base_link +x) and
    pitch (rad, positive looks DOWN)."""

    name: str
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    pitch_down_rad: float


def _default_mounts() -> tuple[CameraMount, ...]:
    return (
        CameraMount(name="front", x_m=0.38, y_m=0.0, z_m=0.22, yaw_rad=0.0, pitch_down_rad=0.60),
        CameraMount(name="rear", x_m=-0.04, y_m=0.0, z_m=0.22, yaw_rad=math.pi, pitch_down_rad=0.60),
        CameraMount(name="left", x_m=0.18, y_m=0.13, z_m=0.22, yaw_rad=math.pi / 2, pitch_down_rad=0.70),
        CameraMount(name="right", x_m=0.18, y_m=-0.13, z_m=0.22, yaw_rad=-math.pi / 2, pitch_down_rad=0.70),
    )


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """The surround camera set. Pinhole, square pixels; vertical field of view in degrees."""

    width_px: int = 160
    height_px: int = 120
    vertical_fov_deg: float = 100.0
    near_m: float = 0.02
    far_m: float = 8.0
    renderer: str = "tiny"  # "tiny" (TinyRenderer, CPU) or "egl" (EGL plugin, if available)
    segmentation: bool = True
    mounts: tuple[CameraMount, ...] = field(default_factory=_default_mounts)


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """What the levels put in the lot."""

    n_static_easy: int = 3
    n_moving_normal: int = 2
    max_moving: int = 4
    parked_length_m: float = 0.46
    parked_width_m: float = 0.29
    parked_height_m: float = 0.12
    parked_lateral_jitter_m: float = 0.03
    parked_rgba: RGBA = (0.70, 0.15, 0.15, 1.0)
    pedestrian_radius_m: float = 0.06
    pedestrian_height_m: float = 0.18
    pedestrian_speed_min_mps: float = 0.10
    pedestrian_speed_max_mps: float = 0.20
    pedestrian_y_min_m: float = 0.10
    pedestrian_y_max_m: float = 1.70
    pedestrian_x_min_m: float = -1.8
    pedestrian_x_max_m: float = 1.8
    pedestrian_goal_margin_m: float = 0.10
    pedestrian_min_separation_m: float = 0.30
    pedestrian_start_clearance_m: float = 0.45
    pedestrian_yield_to_ego: bool = True
    pedestrian_yield_clearance_m: float = 0.05
    pedestrian_turn_back_s: float = 1.0  # blocked this long by the car, a pedestrian turns back; 0 = never
    pedestrian_rgba: RGBA = (0.95, 0.80, 0.10, 1.0)


@dataclass(frozen=True, kw_only=True)
class ImageNoiseConfig:
    """Hard-level image noise (pixel values 0..255)."""

    gaussian_sigma: float = 6.0
    blur_probability: float = 0.5
    blur_kernel_px: int = 3
    brightness_max_delta: float = 25.0
    colour_shift_max: float = 12.0


@dataclass(frozen=True, kw_only=True)
class BoxNoiseConfig:
    """Hard-level detection box noise (metres, radians)."""

    centre_sigma_m: float = 0.03
    yaw_sigma_rad: float = 0.05
    size_sigma_frac: float = 0.05
    miss_probability: float = 0.10
    false_rate_per_frame: float = 0.20
    false_size_min_m: float = 0.10
    false_size_max_m: float = 0.35


@dataclass(frozen=True, kw_only=True)
class JudgeConfig:
    """Episode rules."""

    heading_tol_deg: float = 10.0
    still_speed_mps: float = 0.02
    hold_s: float = 1.0
    timeout_s: float = 60.0
    inside_line_inner_edges: bool = True


@dataclass(frozen=True, kw_only=True)
class PhysicsConfig:
    """Rates: physics steps at physics_hz, control frames at control_hz (integer ratio)."""

    physics_hz: int = 240
    control_hz: int = 20
    gravity_mps2: float = 9.81

    @property
    def substeps(self) -> int:
        return self.physics_hz // self.control_hz

    @property
    def frame_ns(self) -> int:
        return 1_000_000_000 // self.control_hz


@dataclass(frozen=True, kw_only=True)
class TwinConfig:
    """All of the twin's parameters."""

    lot: LotConfig = field(default_factory=LotConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    cameras: CameraConfig = field(default_factory=CameraConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    image_noise: ImageNoiseConfig = field(default_factory=ImageNoiseConfig)
    box_noise: BoxNoiseConfig = field(default_factory=BoxNoiseConfig)
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)

    def __post_init__(self) -> None:
        ph = self.physics
        if ph.physics_hz <= 0 or ph.control_hz <= 0 or ph.physics_hz % ph.control_hz:
            raise ConfigError("physics_hz must be a positive multiple of control_hz")
        if 1_000_000_000 % ph.control_hz:
            raise ConfigError("control_hz must divide 1e9 ns exactly")
        if not 0 <= self.lot.goal_slot < self.lot.n_slots:
            raise ConfigError(f"goal_slot {self.lot.goal_slot} outside 0..{self.lot.n_slots - 1}")
        if self.cameras.renderer not in ("tiny", "egl"):
            raise ConfigError(f"renderer must be 'tiny' or 'egl', got {self.cameras.renderer!r}")
        names = [m.name for m in self.cameras.mounts]
        if len(set(names)) != len(names):
            raise ConfigError(f"camera names must be unique: {names}")

    def override(self, section: str, **values: Any) -> "TwinConfig":
        """A copy with ``values`` replaced in one section; unknown names raise ConfigError."""
        current = getattr(self, section, None)
        if current is None or not dataclasses.is_dataclass(current):
            raise ConfigError(f"unknown config section {section!r}")
        known = {f.name for f in dataclasses.fields(current)}
        unknown = set(values) - known
        if unknown:
            raise ConfigError(f"unknown keys in [{section}]: {sorted(unknown)}")
        return dataclasses.replace(self, **{section: dataclasses.replace(current, **values)})

    @classmethod
    def from_dict(cls, data: Mapping[str, Mapping[str, Any]]) -> "TwinConfig":
        """Build from ``{section: {key: value}}`` (a parsed TOML file); unknown keys raise."""
        cfg = cls()
        for section, values in data.items():
            if section == "cameras" and "mounts" in values:
                values = dict(values)
                values["mounts"] = tuple(
                    m if isinstance(m, CameraMount) else CameraMount(**m) for m in values["mounts"]
                )
            try:
                cfg = cfg.override(section, **values)
            except TypeError as exc:
                raise ConfigError(str(exc)) from exc
        return cfg
