# The live planner's session, published latched on /incision_planner/planner_session (again whenever a plan
# starts or ends) and never recorded. Workers run only jobs of this session's plans in flight, the scorer scores
# only plan scenes of an announced session: a plan bag played into a live graph changes nothing.
std_msgs/Header header                 # stamp: when the planner started
string session_id                      # unique per planner start
string[] plans                         # the plans in flight
