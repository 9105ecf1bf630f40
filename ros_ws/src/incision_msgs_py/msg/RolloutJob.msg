# One candidate to simulate, addressed to one worker.
std_msgs/Header header
string plan_id
uint32 job_id
string worker                          # name of the worker that must run it
uint32 attempt                         # 0 for the first try, incremented when re-assigned
uint32 candidate_id
int32[2] index
geometry_msgs/Point point              # candidate incision point, base frame, m
bool publish_optimum                   # the plan's optimum, run again after the ranking: publish its joint
                                       # states on optimal_joint_states (frame <plan_id>/optimum) and its
                                       # trace markers, not on rollout_joint_states
# A draw of an uncertainty study (incision_planner core/studies.py): the worker runs the plan scene with the
# anatomy moved (p -> R(rotation_vector) (p - centre) + centre + translation, then the forbidden cloud by
# forbidden_shift and the tumour by tumour_shift; base frame, rad and m); the path and the incision stay.
bool perturbed                         # false: the plan scene as it is (every other job)
uint32 draw                            # the draw's number in its study
geometry_msgs/Vector3 rotation_vector  # registration rotation (axis x angle), rad
geometry_msgs/Vector3 translation      # registration translation, m
geometry_msgs/Point centre             # centre of the rotation, m
geometry_msgs/Vector3 forbidden_shift  # organ shift of the forbidden cloud, m
geometry_msgs/Vector3 tumour_shift     # organ shift of the tumour, m
string session_id                      # the planner session that handed it out (PlannerSession)
# A (base, candidate) job of a base-placement study: the worker runs the plan scene seen from a robot standing
# at base_origin (planning frame, m) turned by base_yaw (rad) about z (core/studies.py scene_in_base); `point`
# is the candidate in that base's frame.
bool at_base                           # false: the robot at the plan's own base (every other job)
geometry_msgs/Point base_origin        # m, planning frame
float64 base_yaw                       # rad, about z
# A job of the convergence check (incision_planner core/studies/convergence.py): the worker runs the plan scene
# at dt / dt_divisor for dt_divisor x N steps (the same duration), recording every dt_divisor x record_every-th state.
uint32 dt_divisor                      # 0 or 1: the plan scene's dt (every other job); 2: half of it
