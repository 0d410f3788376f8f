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


def test_the_answer_deadline_brakes_frames_left_waiting_and_never_an_answered_frames_elders():
    """The watchdog of icoil drive's answer deadline (ControllerNodeConfig.answer_deadline_s)."""
    import time

    from icoil.co.lowlevel import BRAKE
    from icoil.controller_node import AnswerDeadline

    fired, published = [], []
    dl = AnswerDeadline(0.05, lambda s: fired.append(s) or BRAKE)
    try:
        dl.arrived(1 * S // 20)
        assert dl.begin(1 * S // 20)               # the loop decides frame 1 ...
        dl.arrived(2 * S // 20)                    # ... while frame 2 arrives
        time.sleep(0.3)                            # a slow decision: both deadlines pass
        assert fired == [S // 20, 2 * S // 20]     # each braked at its own deadline
        assert not dl.finish(S // 20, lambda: published.append(1))   # frame 1's command dropped
        assert not dl.begin(2 * S // 20)           # frame 2 was answered: nothing to decide
        assert [s for s, *_ in dl.drain()] == [S // 20, 2 * S // 20] and dl.drain() == []
        dl.arrived(2 * S // 20)                    # a repeat of an answered frame: no clock
        slow = AnswerDeadline(0.3, lambda s: fired.append(s) or BRAKE)
        try:
            slow.arrived(3 * S // 20)
            slow.arrived(4 * S // 20)              # the loop skips to the newest frame, answers it
            assert slow.begin(4 * S // 20) and slow.finish(4 * S // 20, lambda: published.append(4))
            slow.arrived(3 * S // 20)              # (late, out of order: older than the answer)
            time.sleep(0.6)
        finally:
            slow.close()
        assert published == [4] and fired == [S // 20, 2 * S // 20]  # frame 3 superseded: no brake
    finally:
        dl.close()


def test_a_new_episode_reusing_the_last_ones_stamps_gets_its_own_deadlines():
    """Every twin episode's stamps start again at 0.05 s: a stamp braked in the last episode is
    no answer to the new episode's frame (bench hard 1207-1210 waited 10 s for such frames)."""
    import time

    from icoil.co.lowlevel import BRAKE
    from icoil.controller_node import AnswerDeadline

    fired = []
    dl = AnswerDeadline(0.05, lambda s: fired.append(s) or BRAKE)
    try:
        for k in range(1, 4):                   # episode A: frames 1..3, all braked
            dl.arrived(k * S // 20)
            time.sleep(0.15)
            assert not dl.finish(k * S // 20)
        for k in range(4, 61):                  # ... on to 3 s, answered in time
            assert dl.begin(k * S // 20) and dl.finish(k * S // 20)
        assert dl.begin(S // 20)                # episode B's first frame: open, its own clock
        time.sleep(0.15)
        assert fired == [S // 20, 2 * S // 20, 3 * S // 20, S // 20]
    finally:
        dl.close()


def test_an_episodes_rates_are_one_over_its_median_step_not_its_mean():
    from icoil.controller_node import Decision, EpisodeStats
    from icoil.co.lowlevel import BRAKE

    stats = EpisodeStats()
    for t in (0.0004, 0.0005, 0.0006, 0.0005, 0.05):  # one slow frame (a garbage collection, a preemption)
        stats.add(Decision(command=BRAKE, mode=0, il_time_s=t))
    stats.add(Decision(command=BRAKE, mode=1, co_time_s=0.01))
    d = stats.to_dict()
    assert d["il_p50_s"] == 0.0005 and abs(d["il_hz"] - 2000.0) < 1e-6
    assert abs(d["il_mean_s"] - 0.01040) < 1e-9  # the mean would say 96 Hz
    assert d["co_hz"] == 100.0 and d["mode_share"] == {"il": 5 / 6, "co": 1 / 6}
