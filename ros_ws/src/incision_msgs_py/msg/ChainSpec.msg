# Robot and tool (incision_planner.core.chain.ChainSpec).
RobotSpec robot
ToolSpec tool
