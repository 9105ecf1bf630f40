# One candidate to simulate, addressed to one worker.
std_msgs/Header header
string plan_id
uint32 job_id
string worker                          # name of the worker that must run it
uint32 attempt                         # 0 for the first try, incremented when re-assigned
uint32 candidate_id
int32[2] index
geometry_msgs/Point point              # candidate incision point, base frame
bool publish_optimum                   # the plan's optimum, run again after the ranking: publish its joint
                                       # states on optimal_joint_states (frame <plan_id>/optimum) and its
                                       # trace markers, not on rollout_joint_states
string session_id                      # the planner session that handed it out (PlannerSession)
