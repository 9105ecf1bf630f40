# The validated scene of one plan, published (latched) by the planner for the simulator workers and the scorer.
# Everything in header.frame_id (the robot base frame), metres.
std_msgs/Header header
string plan_id
sensor_msgs/PointCloud2 forbidden      # forbidden-region points (x, y, z; optional uint32 `region`: index per point)
geometry_msgs/Point tumour_center      # m
float64 tumour_radius                  # rho, m; <= 0 disables F_delta
geometry_msgs/PoseArray path           # tool-tip poses of the planned oriented path, m
float64 path_duration_s                # t_o, s
uint32 candidate_count                 # how many rollout results complete the plan
geometry_msgs/Point[] candidates       # the candidate incision points, by candidate_id, m
bool override_weights                  # score this plan with `weights` instead of the scorer's parameters
incision_msgs_py/CostWeights weights
incision_msgs_py/SimulationSettings settings   # every other setting of the rollout (robot, tool, gains, dt, steps, ...)
float64[] body_vertices                # the patient's body mesh (no arm link may enter it): V x 3 vertices, m
uint32[] body_faces                    # and F x 3 vertex indices; both empty: no body
string session_id                      # the planner session that started this plan (PlannerSession)
builtin_interfaces/Time session_started  # when that planner started
string forbidden_from                  # "": `forbidden` is this plan's forbidden cloud. Else `forbidden` is empty and
                                       # the cloud is, unchanged, that of the plan scene of this plan id (same
                                       # session), published at most depth - 1 messages earlier on this topic, so
                                       # a late subscriber's history holds it (planning/cloud_sharing.py)
bool recorded                          # the plan's bag is open: every worker publishes each candidate's joint
                                       # states (latched) even before it has matched the recorder's reader
string[] forbidden_region_names        # names[k]: the region of the forbidden points whose `region` is k (empty:
                                       # unnamed; a cloud without `region` is one region)
