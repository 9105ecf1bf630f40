# The manipulator that carries the tool (incision_planner.core.chain.RobotSpec).
string model                           # "kuka_lwr4plus" (DH below) or "urdf"
float64[] dh_d                         # standard DH parameters, m / rad (kuka_lwr4plus only)
float64[] dh_a                         # m (kuka_lwr4plus only)
float64[] dh_alpha                     # rad (kuka_lwr4plus only)
string urdf_path                       # URDF file (urdf only)
string flange_frame                    # URDF frame the tool is mounted on (urdf only)
float64[] wrist_rpy                    # flange -> wrist rotation (roll, pitch, yaw), rad
float64[] base_xyz                     # the robot's base pose in the scene frame: translation, m
float64[] base_rpy                     # and rotation (roll, pitch, yaw), rad
float64[] mount_xyz                    # tool mounting: the wrist origin in the flange frame, m
