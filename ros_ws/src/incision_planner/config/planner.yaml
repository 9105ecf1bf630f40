# Planner parameters (paper defaults come from the scene file; 0 / "" means "take the scene file's value"); keyed
# /**/planner: the planner node in any namespace (-r __ns:=/or2, a launch file's namespace).
/**/planner:
  ros__parameters:
    scene_file: ""            # scene.json with robot, tool, gains, dt, steps, seed, weights, grid ("" = built-in)
    frame_id: ""              # frame every scene topic must be in ("" = any, as long as they agree)
    robot: ""                 # "" or a robot of core/robots.py ROBOTS: "kuka_lwr4plus", "panda"
    steps: 0                  # N integration steps (built-in scene: 5000)
    dt: 0.0                   # integration step, s (built-in scene: 0.002)
    path_duration_s: 0.0      # t_o, s (built-in scene: 10.0); a PoseArray carries no timing
    tumour_radius: 0.0        # rho, m (0 = the radius that encloses the tumour cloud; paper: 0.01)
    always_record: false      # record every plan, even when the request does not ask
    write_report: true        # with each recorded plan, write its report (heat maps, 3-D trace) next to the bag
    bag_dir: "plans"          # the recording root (relative to the working directory): every bag goes inside it
    allow_client_bag_dirs: true  # a request's bag_dir may name a directory inside the root (never outside it)
    max_bag_bytes: 1073741824 # a bag's size limit, bytes (1 GiB; a paper-grid plan's bag is a few MB; 0 = none)
    min_free_bytes: 1073741824 # free space the recording root's disk keeps, bytes (recording stops below; 0 = none)
    worker_timeout_s: 3.0     # heartbeat silence after which a worker's jobs go to another worker
    job_timeout_s: 0.0        # re-assign a job out longer than this (0 = never)
    no_worker_timeout_s: 10.0 # fail a plan when no worker has been seen for this long
    scorer_timeout_s: 10.0    # fail a plan when the scorer has not ranked it this long after the last result
    plan_timeout_s: 1800.0    # fail a plan that takes longer than this
    max_attempts: 5           # runs of one candidate (malformed/failed results, lost workers) before the plan fails
    max_plans: 8              # plans run at once; more calls wait in line (<= workers' cache_plans, <= 16)
    max_outstanding: 3        # jobs a worker holds at once (its queue hides the round trip between jobs)
    # Request bounds: a call beyond one is refused, naming the field and the parameter.
    max_candidates: 10000     # candidates per call (paper grid: 60; a 2 mm grid: 1196); a grid is counted first
    max_path_poses: 100000    # poses of the path topic (built-in scene: 361)
    max_cloud_points: 1000000 # points per scene cloud (built-in forbidden region: ~4000)
    max_study_draws: 10000    # study rollouts per call: draws x studied candidates; bases x candidates (each)
    call_queue_depth: 1000    # calls the service holds before the planner takes them (rclpy default: 10)
