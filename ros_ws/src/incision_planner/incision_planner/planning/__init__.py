"""A plan's life cycle without ROS: which worker runs which job (:mod:`.dispatch`), and the plan itself from
its slot to its verdict (:mod:`.session`). Plain Python over the core: no rclpy, no message types."""
