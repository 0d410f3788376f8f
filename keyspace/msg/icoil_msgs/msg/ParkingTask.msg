# What the car is asked to do (<ns>/parking/task), in the odom frame.
std_msgs/Header header

# target pose of the rear-axle midpoint (base_link) in the slot
geometry_msgs/Pose2D goal
# the goal slot's centre, heading (the direction its open side faces) and size, m
geometry_msgs/Pose2D slot_center
float64 slot_width_m
float64 slot_depth_m
# drivable rectangle (inner faces of the walls), m
float64 bounds_x_min
float64 bounds_x_max
float64 bounds_y_min
float64 bounds_y_max
