# The answer of one PlanIncision call, as published on a topic (and recorded in the plan's bag).
# Same fields as the service response.
std_msgs/Header header
bool success
string message
string plan_id
geometry_msgs/PointStamped optimal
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
float64 planning_time_s
string settings_json                   # every setting the plan ran with (scene.json layout + summary)
bool bag_complete                      # see PlanIncision.srv
string studies_json                    # see PlanIncision.srv (the studies' answers)
int32 robust_candidate_id
int32[2] robust_index
geometry_msgs/Point robust_point
float64 robust_p_feasible
float64 nominal_p_feasible
