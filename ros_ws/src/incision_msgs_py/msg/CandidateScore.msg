# The score of one candidate incision point (eqs 22-26 of the paper).
# Cost fields are NaN when the candidate is excluded (feasible == false).

# Exclusion reasons (values of `reason`).
uint8 REASON_FEASIBLE = 0
uint8 REASON_VIOLATES_FORBIDDEN_REGION = 1   # a tool link came closer than d_c to a forbidden point
uint8 REASON_IK_FAILED = 2                   # no RCM-consistent initial configuration was found
uint8 REASON_TRACKING_DIVERGED = 3           # tip or RCM error exceeded its bound during the rollout
uint8 REASON_UNREACHABLE = 4                 # the candidate is outside the robot's reach
uint8 REASON_NOT_EVALUATED = 5               # no worker returned a result for it
uint8 REASON_JOINT_LIMIT = 6                 # an arm joint left its position limits
uint8 REASON_JOINT_VELOCITY_LIMIT = 7        # an arm joint moved faster than its velocity limit
uint8 REASON_ARM_BODY_COLLISION = 8          # an arm link (not the tool) entered the patient's body mesh
uint8 REASON_SELF_COLLISION = 9              # two non-adjacent arm links touched

uint32 candidate_id                  # position in the plan's candidate list
int32[2] index                       # grid index [y_r, z_r]; [-1, -1] when the candidate is not from a grid
geometry_msgs/Point point            # candidate incision point, base frame, metres
bool feasible
uint8 reason
string reason_text                   # human-readable detail of the exclusion
float64 f                            # F = F_f + F_delta + F_kappa (eq 26)
float64 f_f                          # repulsive-force term (eq 22)
float64 f_delta                      # pressure-distance term (eq 23)
float64 f_kappa                      # isotropy term (eq 25)
float64 kappa_max                    # max of K_kappa (eq 24)
float64 kappa_mean                   # mean of K_kappa
float64 max_rcm_error_m                # max distance from the incision point to the shaft line, m
float64 max_tip_error_m                # max tip position error after the initial transient, m
float64 min_forbidden_distance_m     # least distance of a tool link to the forbidden region over the run, m
uint32 steps_done                    # steps integrated before the run ended
# Every F term of the metric table by name, F_f, F_delta, F_kappa first (the fields above repeat the
# paper's three); NaN when excluded. A metric added to the table appears here with no interface change.
string[] term_names
float64[] term_values
float64 joint_limit_margin_rad       # least distance of an arm joint to its position limit over the run, rad
float64 joint_velocity_margin_rad_s  # least (velocity limit - |joint velocity|) of the arm joints, rad/s
string forbidden_region              # the region (its scene name, e.g. "liver") a violation touched; "" none/unnamed
