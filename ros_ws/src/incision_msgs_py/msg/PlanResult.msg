# The answer of one PlanIncision call, as published on a topic (and recorded in the plan's bag).
# Same fields as the service response.
std_msgs/Header header
bool success
string message
string plan_id
geometry_msgs/PointStamped optimal     # the optimal incision point, base frame, m
int32[2] optimal_index
uint32 optimal_candidate_id
float64 f
float64 f_f
float64 f_delta
float64 f_kappa
string[] term_names                    # the optimum's F terms by name (see CandidateScore)
float64[] term_values
incision_msgs_py/CandidateScore[] candidates
uint32 dropped_points
string bag_path
float64 planning_time_s                # from the call to the answer, s
string settings_json                   # JSON, a documented extra (see PlanIncision.srv)
bool bag_complete                      # see PlanIncision.srv
string studies_json                    # JSON, a documented extra (see PlanIncision.srv)
int32 robust_candidate_id
int32[2] robust_index
geometry_msgs/Point robust_point       # the robust optimum's incision point, base frame, m
float64 robust_p_feasible              # dimensionless (0..1; NaN: none)
float64 nominal_p_feasible             # dimensionless (0..1; NaN: none)
# Typed copies of what a user reads in settings_json and studies_json (v0.2.0; see PlanIncision.srv).
incision_msgs_py/SimulationSettings settings   # the rollout settings the plan ran with (SI: s, m, rad)
incision_msgs_py/CostWeights weights   # the weights the plan was ranked with
incision_msgs_py/RobustScore[] robust_scores   # uncertainty study: each studied candidate (empty: no study)
incision_msgs_py/WeightInterval[] weight_intervals  # weight sensitivity: one per weight (empty: not asked)
incision_msgs_py/BaseScore[] base_scores       # base placement: one per requested base (empty: not asked)
int32 best_base_index                  # the base of the least F over every (base, candidate) pair (-1: none)
int32 best_base_candidate_id           # and its candidate (-1: none)
int8 convergence_holds                 # the convergence check (check_convergence): 1 the optimum, the runner-up
                                       # order, the outcomes and the weight intervals' runners-up hold at dt/2,
                                       # 0 they do not, -1 not checked (details: studies_json "convergence")
float64 convergence_max_relative_f_change  # max |F(dt/2) - F(dt)| / F(dt) over the checked candidates (NaN: none)
