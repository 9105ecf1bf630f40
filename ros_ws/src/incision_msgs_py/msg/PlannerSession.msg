# The live planner's session, published latched on /incision_planner/planner_session and never recorded.
# Workers and the scorer act only on plan scenes, jobs and results of this session: a plan bag played into a
# live graph (another session's plans) changes nothing.
std_msgs/Header header                 # stamp: when the planner started
string session_id                      # unique per planner start
