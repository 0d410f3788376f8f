"""The controller node's per-stamp input buffer across an episode boundary."""

from icoil.controller_node import StampBuffer, frame_order
from keyspace import msgs

S = 1_000_000_000


def odom(stamp_ns: int, x: float):
    return msgs.odometry(stamp_ns, x, 0.0, 0.0, 0.0, 0.0)


def test_a_new_episode_never_gets_the_last_episodes_boxes():
    buf = StampBuffer(keep=20)
    for k in range(1, 11):                       # episode A: stamps 9.1 .. 10.0 s, x = 1
        buf.add(odom(9 * S + k * S // 10, 1.0), None)
    stamp = S // 20                              # episode B's first frame, 0.05 s
    assert frame_order(10 * S, stamp) == "reset"
    msg, exact, final = buf.pick(stamp, 1.0)
    assert not exact and final and msgs.odometry_state(msg)[0] == 1.0   # what the old code used
    assert buf.drop_after(stamp + S) == 10
    assert buf.pick(stamp, 1.0) == (None, False, False)                 # nothing: worth waiting
    buf.add(odom(stamp, 2.0), None)
    msg, exact, _ = buf.pick(stamp, 1.0)
    assert exact and msgs.odometry_state(msg)[0] == 2.0
    assert buf.drop_after(stamp + S) == 0                               # the new episode's stay
