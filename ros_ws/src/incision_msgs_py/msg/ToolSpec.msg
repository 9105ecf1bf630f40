# The articulated laparoscopic tool (incision_planner.core.chain.ToolSpec).
float64 shaft_length                   # L, m
string[] joint_axes                    # "x" | "y" | "z", one per tool joint
float64[] link_lengths                 # m, one per tool joint
