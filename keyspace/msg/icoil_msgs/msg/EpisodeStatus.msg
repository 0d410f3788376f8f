# Status of a parking episode in the twin (<ns>/episode/status).
std_msgs/Header header

uint8 RUNNING = 0
uint8 SUCCESS = 1
uint8 COLLISION = 2
uint8 TIMEOUT = 3

uint8 outcome
uint32 seed
string level
uint64 frame
float64 sim_time_s
float64 parking_time_s
float64 position_error_m
float64 heading_error_deg
# the object the ego touched, when outcome is COLLISION
string collision_with
