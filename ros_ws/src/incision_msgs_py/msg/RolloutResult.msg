# The outcome of one rollout with its full-rate per-step metric sets (section V of the paper),
# so the scorer can re-weight without simulating again.
std_msgs/Header header
string plan_id
uint32 job_id
string worker
uint32 candidate_id
int32[2] index
geometry_msgs/Point point
uint8 reason                           # a CandidateScore.REASON_* value
string reason_text
uint32 steps_done
float64[] k_c                          # |F_r{1}| per step: repulsive force along the shaft
float64[] k_tau                        # |F_r{2:4}| per step: repulsive torque about the incision
float64[] k_a                          # |F_r{5:m+4}| per step: repulsive torque on the tool joints
float64[] k_delta                      # total pressure distance per step (eq 27)
float64[] k_kappa                      # isotropy kappa(J_e) per step (eq 24)
float64 max_rcm_error_m
float64 max_tip_error_m
float64 min_forbidden_distance_m
float64 elapsed_s
