# Every setting of a rollout besides the scene geometry: a field-by-field mirror of
# incision_planner.core.rollout.SimulationSettings (a test keeps the two in step). Units: SI (s, m, rad).
ChainSpec chain
AdmittanceGains gains
RepulsionParams repulsion
float64 dt                             # integration step, s
uint32 steps                           # N
float64[] seed_q                       # IK seed [q_k, q_a], rad
float64 ik_tolerance
uint32 ik_max_iterations
float64 tip_error_bound                # m
float64 rcm_error_bound                # m
float64 transient_s                    # s
uint32 record_every                    # keep every k-th joint state of the trajectory
bool check_joint_limits                # exclude a candidate whose arm leaves its joint position limits
bool check_velocity_limits             # ... its joint velocity limits
bool self_collision                    # ... whose non-adjacent arm links touch
