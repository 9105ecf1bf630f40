# Heartbeat of a simulator worker.
std_msgs/Header header
string worker
uint32 queued                          # jobs waiting in its queue
bool busy
string session_id                      # the planner session the worker serves ("" before it heard of one)
