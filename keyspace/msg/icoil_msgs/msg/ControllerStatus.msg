# iCOIL controller status, one per control frame (<ns>/icoil/status).
std_msgs/Header header

uint8 MODE_IL = 0
uint8 MODE_CO = 1
uint8 MODE_STOP = 2

# the mode that produced this frame's command
uint8 mode
# HSA terms (paper Sec. IV-C): average uncertainty U_i (nats), average complexity C_i,
# the ratio U_i / C_i and the threshold lambda it is compared with
float64 uncertainty
float64 complexity
float64 ratio
float64 lambda_threshold
# frames left in the guard window after the last switch (0 = free to switch)
uint32 guard_frames_left
# per-frame entropy omega_i of the IL output (nats)
float64 entropy
# wall-clock compute time of this frame's modes, seconds (0 when the mode did not run)
float64 il_solve_time_s
float64 co_solve_time_s
# the sim/source time of the frame this command answers, ns since the epoch
int64 frame_stamp_ns
# wall-clock time from this frame's odometry in to its command out, ns: the latency CO's
# prediction assumed (the node's recent measurement) and this frame's own (0 = not measured)
int64 expected_latency_ns
int64 latency_ns
# free-form detail (planner state, fallback reason)
string detail
