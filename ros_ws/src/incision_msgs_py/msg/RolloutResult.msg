# The outcome of one rollout with its full-rate per-step metric sets (section V of the paper),
# so the scorer can re-weight without simulating again.
std_msgs/Header header
string plan_id
uint32 job_id
string worker
uint32 candidate_id
int32[2] index
geometry_msgs/Point point              # candidate incision point, base frame, m
uint8 reason                           # a CandidateScore.REASON_* value
string reason_text
uint32 steps_done
# The per-step sets by name, one per row of the metric table (core/metrics.py; the paper's: k_c |F_r{1}|,
# k_tau |F_r{2:4}|, k_a |F_r{5:m+4}|, k_delta pressure distance (eq 27), k_kappa isotropy (eq 24)):
# set_values holds len(set_names) x steps_done values, set after set.
string[] set_names
float64[] set_values
float64 max_rcm_error_m                # max distance from the incision point to the shaft line, m
float64 max_tip_error_m                # max tip position error after the initial transient, m
float64 min_forbidden_distance_m       # least distance of a tool link to the forbidden region, m
float64 elapsed_s                      # wall time of the rollout, s
float64 joint_limit_margin_rad         # least distance of an arm joint to its position limit, rad (< 0: beyond)
float64 joint_velocity_margin_rad_s    # least (velocity limit - |joint velocity|) of the arm joints, rad/s
string session_id                      # the job's session, echoed
string forbidden_region                # the region (its scene name) a REASON_VIOLATES_FORBIDDEN_REGION touched; ""
                                       # otherwise or for an unnamed cloud
