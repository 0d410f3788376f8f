# Vehicle status as the car (or its twin) reports it (<ns>/vehicle/status).
std_msgs/Header header

uint8 GEAR_FORWARD = 0
uint8 GEAR_REVERSE = 1

# signed speed of the rear axle midpoint, m/s (negative when reversing)
float32 speed_mps
# bicycle front steering angle, rad, positive to the left (CCW)
float32 steering_angle_rad
uint8 gear
# true when the drive-by-wire system accepts commands
bool enabled
# true in manual (remote-control) mode
bool manual_mode
bool estop
# fault bit flags as defined by the source (docs/can.md for the car)
uint32 faults
float32 battery_voltage_v
