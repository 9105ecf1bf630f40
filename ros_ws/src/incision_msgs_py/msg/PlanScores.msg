# The scorer's ranking of one plan (re-published whenever its weights change).
std_msgs/Header header
string plan_id
bool complete                          # every candidate has a result
uint32 done
uint32 total
int32 optimal_candidate_id             # -1 when no candidate is feasible (or none scored yet)
incision_msgs_py/CostWeights weights   # the weights these scores were computed with
incision_msgs_py/CandidateScore[] candidates  # complete: every candidate; interim: those scored since the last
