# The names of the forbidden cloud's regions (latched on scene/forbidden_regions, beside scene/forbidden).
# scene/forbidden may carry an integer field `region` per point: names[k] names the points whose region is k
# ("liver", "vessel"). Optional for senders: without this message, or without the field, a violation names no
# region ("region k" for an index without a name).
std_msgs/Header header                 # frame_id: the forbidden cloud's
string[] names
