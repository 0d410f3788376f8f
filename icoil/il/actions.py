"""The paper's action discretization: M classes over (throttle, brake, steer, reverse).

IL is a classifier (paper §IV-A): every expert command is mapped to the nearest of M discrete
actions and the network predicts the class. The default table suits low-speed parking of the
1:10 car, whose powertrain turns throttle into a target speed ``v_cmd = throttle * 1.0 m/s``:

=====  ========  =====  =====  =======  ===============================
index  throttle  brake  steer  reverse  meaning
=====  ========  =====  =====  =======  ===============================
0      0.0       1.0    0.0    False    stop (full brake, hold)
1      0.3       0.0    -1.0   False    forward creep 0.3 m/s, full left
2      0.3       0.0    -0.5   False    forward creep, half left
3      0.3       0.0    0.0    False    forward creep, straight
4      0.3       0.0    0.5    False    forward creep, half right
5      0.3       0.0    1.0    False    forward creep, full right
6      0.3       0.0    -1.0   True     reverse creep 0.3 m/s, full left
7      0.3       0.0    -0.5   True     reverse creep, half left
8      0.3       0.0    0.0    True     reverse creep, straight
9      0.3       0.0    0.5    True     reverse creep, half right
10     0.3       0.0    1.0    True     reverse creep, full right
=====  ========  =====  =====  =======  ===============================

Steer follows CARLA's sign (``steer > 0`` turns right; bicycle angle ``-steer * 0.5 rad``).

Encoding rule (:meth:`ActionTable.encode`), documented because the dataset depends on it:
a command is *stop* when ``brake >= brake_threshold`` or ``throttle < move_throttle_threshold``
(coasting counts as stop: the car is expected to stand still); otherwise it is the moving class
of its gear (``reverse``) whose steer level is nearest, ties going to the smaller ``|steer|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from icoil.il.errors import InvalidActionError

__all__ = ["ActionCommand", "ActionTable", "DEFAULT_ACTION_TABLE"]


@dataclass(frozen=True, kw_only=True)
class ActionCommand:
    """One control command: the fields of carla_msgs/msg/CarlaEgoVehicleControl IL sets.

    ``throttle`` and ``brake`` in [0, 1] (unitless), ``steer`` in [-1, 1] (> 0 turns right),
    ``reverse`` selects the reverse gear.
    """

    throttle: float
    brake: float
    steer: float
    reverse: bool
    hand_brake: bool = False


@dataclass(frozen=True, kw_only=True)
class ActionTable:
    """The discrete action set: one stop class, then forward and reverse creep per steer level.

    ``creep_throttle`` is unitless; with the shared powertrain it is the creep speed in m/s
    (target speed = throttle * MAX_SPEED_MPS, 1.0 m/s).
    """

    steer_levels: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    creep_throttle: float = 0.3
    stop_brake: float = 1.0
    brake_threshold: float = 0.1
    move_throttle_threshold: float = 0.1
    _classes: tuple[ActionCommand, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        levels = tuple(float(s) for s in self.steer_levels)
        if not levels or any(not -1.0 <= s <= 1.0 for s in levels) or sorted(levels) != list(levels):
            raise InvalidActionError(f"steer_levels must be sorted values in [-1, 1], got {levels}")
        if len(set(levels)) != len(levels):
            raise InvalidActionError(f"steer_levels must be distinct, got {levels}")
        if not 0.0 < self.creep_throttle <= 1.0:
            raise InvalidActionError(f"creep_throttle must be in (0, 1], got {self.creep_throttle}")
        if not 0.0 < self.stop_brake <= 1.0:
            raise InvalidActionError(f"stop_brake must be in (0, 1], got {self.stop_brake}")
        object.__setattr__(self, "steer_levels", levels)
        classes = [ActionCommand(throttle=0.0, brake=float(self.stop_brake), steer=0.0, reverse=False)]
        for reverse in (False, True):
            for s in levels:
                classes.append(
                    ActionCommand(throttle=float(self.creep_throttle), brake=0.0, steer=s, reverse=reverse)
                )
        object.__setattr__(self, "_classes", tuple(classes))

    STOP_INDEX = 0

    @property
    def num_classes(self) -> int:
        """M, the number of classes (1 + 2 * len(steer_levels))."""
        return len(self._classes)

    @property
    def classes(self) -> tuple[ActionCommand, ...]:
        """All classes in index order."""
        return self._classes

    def decode(self, index: int) -> ActionCommand:
        """The command of class ``index``; :class:`InvalidActionError` if out of range."""
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise InvalidActionError(f"class index must be an integer, got {index!r}")
        i = int(index)
        if not 0 <= i < len(self._classes):
            raise InvalidActionError(f"class index {i} outside [0, {len(self._classes)})")
        return self._classes[i]

    #: the smallest throttle a command without brake can have and still mean to move (the
    #: expert's first frame out of a standstill asks for 0.05 m/s: see ``intent_label``)
    INTENT_THROTTLE_MIN = 0.01

    def intends_motion(self, throttle: float, brake: float, hand_brake: bool = False) -> bool:
        """True when a command means to move the car: no hand brake, brake below the threshold and
        some throttle. (NaN is not motion.)"""
        return (not hand_brake and brake < self.brake_threshold and throttle > self.INTENT_THROTTLE_MIN)

    def encode(self, throttle: float, brake: float, steer: float, reverse: bool) -> int:
        """The class index nearest to a continuous command (rule in the module docstring).

        Inputs are clamped to their ranges (throttle, brake in [0, 1]; steer in [-1, 1]);
        NaN or infinite values raise :class:`InvalidActionError`.
        """
        values = (float(throttle), float(brake), float(steer))
        if not all(math.isfinite(v) for v in values):
            raise InvalidActionError(f"non-finite command {values}")
        t = min(max(values[0], 0.0), 1.0)
        b = min(max(values[1], 0.0), 1.0)
        s = min(max(values[2], -1.0), 1.0)
        if b >= self.brake_threshold or t < self.move_throttle_threshold:
            return self.STOP_INDEX
        levels = self.steer_levels
        best = min(range(len(levels)), key=lambda k: (abs(levels[k] - s), abs(levels[k])))
        return 1 + (len(levels) if reverse else 0) + best

    def encode_command(self, command: ActionCommand) -> int:
        """:meth:`encode` for an :class:`ActionCommand` (a hand brake counts as stop)."""
        if command.hand_brake:
            return self.STOP_INDEX
        return self.encode(command.throttle, command.brake, command.steer, command.reverse)

    def is_reverse(self, index: int) -> bool:
        """Whether class ``index`` drives in reverse gear."""
        return self.decode(index).reverse

    def label(self, index: int) -> str:
        """A short name for class ``index``: ``stop``, ``F+0.5`` (forward, steer 0.5), ``R-1.0``."""
        c = self.decode(index)
        if c.throttle == 0.0:
            return "stop"
        return f"{'R' if c.reverse else 'F'}{c.steer:+.1f}"

    def to_dict(self) -> dict:
        """Plain-data form stored in checkpoints and dataset cards."""
        return {
            "steer_levels": list(self.steer_levels),
            "creep_throttle": self.creep_throttle,
            "stop_brake": self.stop_brake,
            "brake_threshold": self.brake_threshold,
            "move_throttle_threshold": self.move_throttle_threshold,
        }

    @classmethod
    def from_dict(cls, data: dict) -> "ActionTable":
        """Inverse of :meth:`to_dict`; :class:`InvalidActionError` on unknown or bad fields."""
        known = {"steer_levels", "creep_throttle", "stop_brake", "brake_threshold", "move_throttle_threshold"}
        if not isinstance(data, dict) or set(data) - known:
            raise InvalidActionError(f"not an action table: {data!r}")
        kwargs = dict(data)
        if "steer_levels" in kwargs:
            kwargs["steer_levels"] = tuple(kwargs["steer_levels"])
        return cls(**kwargs)

    def describe(self) -> list[dict]:
        """The table of classes as rows (index, throttle, brake, steer, reverse)."""
        return [
            {"index": i, "throttle": c.throttle, "brake": c.brake, "steer": c.steer, "reverse": c.reverse}
            for i, c in enumerate(self._classes)
        ]


DEFAULT_ACTION_TABLE = ActionTable()
