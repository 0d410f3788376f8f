"""The action table: classes, nearest-class encoding, decoding, serialisation."""

import math

import numpy as np
import pytest

from icoil.il.actions import DEFAULT_ACTION_TABLE, ActionCommand, ActionTable
from icoil.il.errors import ILError, InvalidActionError

T = DEFAULT_ACTION_TABLE


def test_default_table_has_stop_then_forward_then_reverse():
    assert T.num_classes == 11
    assert T.decode(0) == ActionCommand(throttle=0.0, brake=1.0, steer=0.0, reverse=False)
    assert [c.steer for c in T.classes[1:6]] == [-1.0, -0.5, 0.0, 0.5, 1.0]
    assert not any(c.reverse for c in T.classes[1:6]) and all(c.reverse for c in T.classes[6:])
    # creep speed with the shared powertrain: v = throttle * 1.0 m/s
    assert all(0.25 <= c.throttle * 1.0 <= 0.35 for c in T.classes[1:])


def test_every_class_encodes_to_itself():
    for i, c in enumerate(T.classes):
        assert T.encode(c.throttle, c.brake, c.steer, c.reverse) == i
        assert T.encode_command(c) == i


@pytest.mark.parametrize(
    ("cmd", "want"),
    [
        ((0.3, 0.0, 0.2, False), 3),     # nearest steer 0
        ((0.3, 0.0, 0.3, False), 4),     # nearest 0.5
        ((0.3, 0.0, 0.25, False), 3),    # tie -> smaller |steer|
        ((0.3, 0.0, -0.25, True), 8),    # tie in reverse -> straight reverse
        ((0.8, 0.0, -2.0, True), 6),     # clamped steer -> full left reverse
        ((0.3, 0.5, 0.0, False), 0),     # braking -> stop
        ((0.05, 0.0, 1.0, True), 0),     # coasting -> stop
    ],
)
def test_nearest_class(cmd, want):
    assert T.encode(*cmd) == want


def test_hand_brake_is_stop():
    assert T.encode_command(ActionCommand(throttle=0.3, brake=0.0, steer=1.0, reverse=False, hand_brake=True)) == 0


def test_bad_commands_and_indices_raise_clear_errors():
    with pytest.raises(InvalidActionError):
        T.encode(math.nan, 0.0, 0.0, False)
    with pytest.raises(InvalidActionError):
        T.decode(11)
    with pytest.raises(ValueError):
        T.decode(-1)
    with pytest.raises(ILError):
        T.decode(True)
    assert T.decode(np.int16(5)).steer == 1.0


def test_round_trip_dict_and_custom_table():
    table = ActionTable(steer_levels=(-1.0, 0.0, 1.0), creep_throttle=0.25)
    assert table.num_classes == 7
    assert ActionTable.from_dict(table.to_dict()) == table
    assert ActionTable.from_dict(T.to_dict()) == T
    with pytest.raises(InvalidActionError):
        ActionTable(steer_levels=(0.5, -0.5))
    with pytest.raises(InvalidActionError):
        ActionTable.from_dict({"bogus": 1})


def test_labels_and_rows():
    assert T.label(0) == "stop" and T.label(1) == "F-1.0" and T.label(10) == "R+1.0"
    rows = T.describe()
    assert len(rows) == 11 and rows[8] == {"index": 8, "throttle": 0.3, "brake": 0.0, "steer": 0.0, "reverse": True}
