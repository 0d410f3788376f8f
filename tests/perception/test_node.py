"""End to end through a real router: twin node (lockstep, cameras) -> perceive node -> boxes."""

from __future__ import annotations

import math
import threading
import time
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np

from icoil.perception.node import PerceptionNode, PerceptionNodeConfig
from keyspace import msgs, topics
from keyspace.keys import SENSOR_QOS
from keyspace.node import Node
from twin.config import TwinConfig
from twin.node import TwinNode, TwinNodeConfig
from twin.scenarios import make_scenario
from twin.sim import TwinSim


@contextmanager
def lockstep_rig(zenoh_config, config: TwinConfig, throttle: float):
    """A lockstep twin with cameras, a perceive node, and a controller stand-in that answers
    every odometry with ``throttle``; ``rig.detections`` collects what perception publishes."""
    with Node("twin", "/twin", config=zenoh_config) as tn, Node("perception", "/twin", config=zenoh_config) as pn, \
            Node("ctl", "/twin", config=zenoh_config) as cn, TwinSim(config) as sim, \
            PerceptionNode(pn, PerceptionNodeConfig()) as perception:
        rig = SimpleNamespace(ctl=cn, sim=sim, perception=perception, detections=[])
        cmd = cn.create_publisher(topics.CONTROL_CMD.resolve("/twin"), topics.CONTROL_CMD.typename)
        cn.create_subscription(topics.ODOM.resolve("/twin"), topics.ODOM.typename,
                               lambda m, i: cmd.publish(msgs.vehicle_control(msgs.stamp_ns(m.header),
                                                                             throttle=throttle)))
        cn.create_subscription(topics.DETECTIONS.resolve("/twin"), topics.DETECTIONS.typename,
                               lambda m, i: rig.detections.append(m))
        rig.twin = TwinNode(sim, tn, TwinNodeConfig(lockstep=True, compute_latency="zero", cameras=True,
                                                    command_wait_s=2.0))
        yield rig


def test_twin_to_perception_to_detections(zenoh_config):
    config = TwinConfig().override("judge", timeout_s=1.5)
    got_bev: list = []
    with lockstep_rig(zenoh_config, config, throttle=0.2) as rig:
        cn, sim, perception, twin, got_det = rig.ctl, rig.sim, rig.perception, rig.twin, rig.detections
        cn.create_subscription(topics.BEV_IMAGE.resolve("/twin"), topics.BEV_IMAGE.typename,
                               lambda m, i: got_bev.append(m), qos=SENSOR_QOS)
        # bad input first: a malformed image (data shorter than step x height) is counted, not fatal
        bad = cn.create_publisher(topics.CAMERA_IMAGE.resolve("/twin", "front"), topics.CAMERA_IMAGE.typename,
                                  SENSOR_QOS)
        time.sleep(0.5)
        img = msgs.image(np.zeros((4, 4, 3), np.uint8), 1, "twin/front_optical")
        img.data = img.data[:10]
        bad.publish(img)
        scenario = make_scenario("normal", 3, config=config)
        record = twin.run_episode(scenario)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and perception.counts["frames"] < 28:
            time.sleep(0.05)
        time.sleep(0.3)
        gt = sim.objects(include_walls=False)
        counts = dict(perception.counts)
    assert record.outcome == "timeout"
    assert counts["bad_images"] >= 1 and counts["errors"] == 0
    assert counts["frames"] >= 25, counts  # 30 frames, the first may precede the calibration
    assert len(got_bev) >= 25 and got_bev[-1].width == 160 and got_bev[-1].encoding == "rgb8"
    last = got_det[-1]
    assert last.header.frame_id == "twin/odom" and last.detections
    stamps = [msgs.stamp_ns(m.header) for m in got_det]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    boxes = [msgs.detection_box(d) for d in last.detections]
    # the goal's neighbours (slots 4 and 6) are found within 10 cm, with stable track ids
    cars = [g for g in gt if g.kind == "parked_car"][:2]
    for g in cars:
        e = min(math.hypot(b[0] - g.x_m, b[1] - g.y_m) for b in boxes if b[5] == "parked_car")
        assert e < 0.10, (g, boxes)
    first_ids = {d.id for d in got_det[len(got_det) // 2].detections if d.results[0].hypothesis.class_id == "parked_car"}
    assert first_ids & {b[7] for b in boxes}


def test_frames_without_calibration_are_counted(zenoh_config):
    with Node("perception", "/twin", config=zenoh_config) as pn, Node("src", "/twin", config=zenoh_config) as sn, \
            PerceptionNode(pn, PerceptionNodeConfig()) as perception:
        pubs = {c: sn.create_publisher(topics.CAMERA_IMAGE.resolve("/twin", c), topics.CAMERA_IMAGE.typename, SENSOR_QOS)
                for c in topics.CAMERAS}
        time.sleep(0.5)
        # frames keep coming (the first may go before the subscription matches on a loaded machine)
        stamp, deadline = 10, time.monotonic() + 10
        while time.monotonic() < deadline and perception.counts["no_calibration"] < 2:
            for c, p in pubs.items():
                p.publish(msgs.image(np.zeros((120, 160, 3), np.uint8), stamp, f"twin/{c}_optical"))
            stamp += 10
            time.sleep(0.1)
        assert perception.counts["no_calibration"] >= 2 and perception.counts["frames"] == 0
        assert threading.active_count() > 0


def test_a_new_episode_is_seen_through_its_own_odometry(zenoh_config):
    """Two episodes in one twin process (as `icoil twin --episodes N` runs them): the second one's
    stamps repeat the first's, and its boxes must come from its own poses, not the last episode's
    odometry at the same stamp (that bug put boxes where the car had been, and the car into a
    pedestrian, in every bench episode after a chunk's first)."""
    config = TwinConfig().override("judge", timeout_s=2.0)
    episodes = []
    with lockstep_rig(zenoh_config, config, throttle=0.0) as rig:
        sim, perception, twin, got = rig.sim, rig.perception, rig.twin, rig.detections
        time.sleep(0.5)
        for seed in (1, 2):
            n0 = perception.counts["frames"]
            record = twin.run_episode(make_scenario("easy", seed, config=config))
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and perception.counts["frames"] < n0 + 35:
                time.sleep(0.05)
            time.sleep(0.3)
            episodes.append((record, [g for g in sim.objects(include_walls=False) if g.kind == "parked_car"],
                             list(got)))
            got.clear()
        resets = perception.counts.get("episode_resets")
    (rec_a, _, _), (rec_b, cars_b, dets_b) = episodes
    assert math.dist(rec_a.start_pose[:2], rec_b.start_pose[:2]) > 0.3   # the episodes start apart
    early = [m for m in dets_b if msgs.stamp_ns(m.header) <= 500_000_000]
    assert len(early) >= 5
    errors = [min(math.hypot(b[0] - g.x_m, b[1] - g.y_m) for g in cars_b)
              for m in early for b in map(msgs.detection_box, m.detections) if b[5] == "parked_car"]
    # every parked car seen early in episode 2 is where episode 2 has one (the last episode's
    # poses would put them 0.3 m or more off)
    assert len(errors) >= 10 and max(errors) < 0.2 and float(np.median(errors)) < 0.05, errors
    assert resets == 1
