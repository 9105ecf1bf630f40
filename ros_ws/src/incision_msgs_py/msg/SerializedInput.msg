# One message as a node received it, kept for a bag: the planner hands its recorder the scene inputs a plan
# planned with (RecordPlan), so the plan's bag holds them whether or not their publisher is still up.
string topic                           # as on the graph (fully qualified: /scene/forbidden, /or2/scene/path)
string type                            # pkg/msg/Type
uint8[] data                           # the message serialized (CDR, encapsulation header first), exact length
builtin_interfaces/Time received       # when it was received (the bag's log time), system clock
