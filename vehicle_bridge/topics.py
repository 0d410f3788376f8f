"""Topics the bridge, the ECU and the twin's plant mode use beyond keyspace.topics.

The names are relative to the vehicle namespace (``/car``). ``twin/plant.py`` spells the same
names (twin must not import vehicle_bridge); tests/vehicle_bridge/test_plant_mode.py checks
the two agree. Candidates for keyspace.topics.
"""

from __future__ import annotations

from keyspace.topics import TopicSpec

INITIAL_POSE = TopicSpec(
    name="initialpose", typename="geometry_msgs/msg/PoseWithCovarianceStamped", rate="on demand",
    producer="operator (rviz 2D pose estimate) or the twin in plant mode", consumers="bridge",
    description="resets the bridge's wheel odometry to this pose of base_link in odom")
BATTERY = TopicSpec(
    name="vehicle/battery", typename="sensor_msgs/msg/BatteryState", rate="2 Hz",
    producer="bridge", consumers="operators, recorder")
PLANT_ACTUATION = TopicSpec(
    name="plant/actuation", typename="ackermann_msgs/msg/AckermannDriveStamped", rate="50 Hz",
    producer="ECU emulator (--plant twin)", consumers="twin (--plant)",
    description="target speed (m/s, signed), |acceleration| toward it (m/s^2), bicycle "
                "steering angle (rad, CCW+) and its rate")
PLANT_STATE = TopicSpec(
    name="plant/state", typename="icoil_msgs/msg/VehicleStatus", rate="per twin frame (20 Hz)",
    producer="twin (--plant)", consumers="ECU emulator (--plant twin)",
    description="the twin car's true speed, steering angle and gear")
