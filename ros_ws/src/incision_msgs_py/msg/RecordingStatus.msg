# A recorded plan's bag and report, published (latched) by the planner's recorder: when a recording fails,
# when the bag is closed, and when the report next to it is written. A plan's recording is over when
# bag_closed and report_closed are both true.
std_msgs/Header header
string plan_id
string bag_path
bool bag_closed                        # nothing more is written to the bag: it can be read
bool bag_complete                      # closed after the plan's result and all of its traffic (false: cut short)
string report_path                     # the report's directory ("" when none is written)
bool report_closed                     # the report is written, failed (see message), or none is written
string message                         # what went wrong ("recording stopped: ...", "report not written: ...")
