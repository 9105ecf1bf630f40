# A robot base pose of the base-placement study (incision_planner core/studies/bases.py BasePose): the robot
# stands at `origin` of the planning frame (the frame the scene is given in), turned by `yaw` about its z axis.
geometry_msgs/Point origin             # the base's origin, planning frame, m
float64 yaw                            # rotation about the planning frame's z axis, rad
