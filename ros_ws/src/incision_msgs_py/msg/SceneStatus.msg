# The scene the planner holds, published latched on /incision_planner/scene_status whenever a scene topic
# arrives (and once at the planner's start, holding nothing). Never recorded. A scene publisher (replay --scene,
# scene_publisher) keeps its latched publishers until this status shows its messages; plan_client --wait-scene
# calls once the scene is ready. Parallel arrays, one entry per scene topic held.
std_msgs/Header header                 # stamp: when published; frame_id: the frame every held topic shares ("" if none, or they differ)
string[] topics                        # the scene topics held, as on the graph (/scene/forbidden, /or2/scene/path)
string[] types                         # their message types (sensor_msgs/msg/PointCloud2, geometry_msgs/msg/PoseArray)
uint32[] sizes                         # points of a cloud (width x height), else entries of its first list (poses, names)
uint64[] bytes                         # the serialized message's length (CDR, exact), bytes
builtin_interfaces/Time[] stamps       # each message's header stamp
string[] frame_ids                     # each message's header frame_id
builtin_interfaces/Time[] received     # when the planner received each (its system clock)
string[] missing                       # the required scene topics not held yet (a call now would be refused)
bool ready                             # every required scene topic is held
