# One rollout's (decimated) joint trajectory in one message: a simulator worker sends it for a recorded plan on
# incision_planner/rollout_trajectories, and the recorder expands it, in its own process, into the bag's
# sensor_msgs/JointState stream (one state per row, names and values as here) and its /tf. Thousands of small
# JointState messages through DDS cost a recorded plan more than the plan itself.
std_msgs/Header header      # stamp: when the worker sent it; frame_id: the JointState frame of its rows,
                            # "<plan_id>/candidate_<k>", or "<plan_id>/optimum" for the optimum's run
string plan_id              # right after the header: the recorder reads the owner from the bytes
uint32 candidate_id
bool optimum                # the plan's optimum, published once more after the ranking (optimal_joint_states)
float64 duration_s          # the rollout's full simulated length, steps x dt, s: every row is stamped before it
string[] joint_names        # n + m: the arm's joints, then the tool's (the JointState names)
float64[] times_s           # (K,) simulated time of each row from the path's start, s; K = 0: no rollout
float64[] positions         # (K * (n + m),) joint positions, rad, row-major: row k's at [k (n + m), (k + 1) (n + m))
