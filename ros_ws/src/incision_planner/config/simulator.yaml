# Simulator worker parameters; the same file serves every worker (match any node name).
/**:
  ros__parameters:
    engine: "fast"              # "fast" (compiled) or "reference" (equation by equation)
    heartbeat_period_s: 0.5     # how often the worker tells the planner it is alive
    publish_joint_states: true  # publish each rollout's (decimated) JointState trajectory
    scene_wait_s: 10.0          # how long a job waits for its plan scene
    cache_plans: 16             # plan scenes kept, least recently used first out (>= the planner's max_plans)
