"""A recorded plan's trajectories (RolloutTrajectory, one per rollout), expanded in the recorder's process into
what its bag holds: one ``sensor_msgs/JointState`` per row on the candidate's (or the optimum's) stream, the arm's
``/tf`` at the same stamps, and ``/tf_static`` once, all on the plan's one time base (:class:`PlanTimeline`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from incision_msgs_py.msg import RolloutTrajectory
from rclpy.serialization import deserialize_message

from ...bag.cdr import joint_state_cdrs, stamps_of
from ...bag.tf import JointTree, tf_message_cdrs
from .. import topics


@dataclass(frozen=True)
class BagMessage:
    """One message for a plan's bag: the topic's row name, its exact CDR, its log time (ns since the epoch)."""

    topic: str
    data: bytes
    log_time_ns: int


@dataclass
class PlanTimeline:
    """A plan's time base in its bag: candidate ``k``'s rows are stamped and logged at ``start_ns + k slot +
    t`` (``t``: the row's simulated time, ``slot``: the rollouts' full length, steps x dt), the candidates one
    after another in candidate order whatever order their rollouts ended in; the optimum's trajectory again in
    the slot after the last candidate's.

    start_ns : the plan's wall-clock start, ns since the epoch (its bag's opening).
    """

    start_ns: int
    last_candidate: int = -1  # the largest candidate id laid out so far

    def offset_ns(self, candidate_id: int, optimum: bool, slot_ns: int, candidate_count: int) -> int:
        """Where a trajectory's simulated time 0 lies, ns since the epoch (``candidate_count``: the plan's, 0 if
        unknown)."""
        if optimum:
            return self.start_ns + max(candidate_count, self.last_candidate + 1) * slot_ns
        self.last_candidate = max(self.last_candidate, candidate_id)
        return self.start_ns + candidate_id * slot_ns


@dataclass
class TrajectoryExpander:
    """One recorded plan's expansion (see the module's docstring); ``static_written``: its /tf_static is in."""

    timeline: PlanTimeline
    static_written: bool = False
    _tree: tuple[str, JointTree] | None = field(default=None, repr=False)  # (URDF text, its joints)

    def _joint_tree(self, urdf: str) -> JointTree:
        if self._tree is None or self._tree[0] != urdf:
            self._tree = (urdf, JointTree.from_urdf(urdf))
        return self._tree[1]

    def expand(self, data: bytes, urdf: str, candidate_count: int) -> tuple[RolloutTrajectory, list[BagMessage]]:
        """The bag's messages of one RolloutTrajectory's CDR ``data``: its JointState rows (the rows of
        ``positions`` in order, names as sent), then, with a ``urdf`` (the plan's robot_description, "" = none),
        /tf_static (the first time) and one /tf per row. Raises ValueError for a malformed trajectory or URDF."""
        msg = deserialize_message(data, RolloutTrajectory)
        names = list(msg.joint_names)
        times = np.frombuffer(msg.times_s, dtype=float) if len(msg.times_s) else np.zeros(0)
        positions = np.frombuffer(msg.positions, dtype=float) if len(msg.positions) else np.zeros(0)
        if len(positions) != len(times) * len(names):
            raise ValueError(f"plan {msg.plan_id} trajectory {msg.header.frame_id}: {len(positions)} positions for "
                             f"{len(times)} rows of {len(names)} joints")
        if not np.all(np.isfinite(times)) or (len(times) and (np.any(np.diff(times) < 0) or times[0] < 0)):
            raise ValueError(f"plan {msg.plan_id} trajectory {msg.header.frame_id}: times_s not finite, from 0 on, "
                             "in order")
        stamps = stamps_of(times)  # the worker's JointState stamps of the same rows
        slot_ns = max(round(msg.duration_s * 1e9), int(stamps[-1]) + 1 if len(stamps) else 0)
        at = self.timeline.offset_ns(msg.candidate_id, msg.optimum, slot_ns, candidate_count) + stamps
        q = positions.reshape(len(stamps), len(names))
        stream = topics.OPTIMAL_JOINT_STATES if msg.optimum else topics.ROLLOUT_JOINT_STATES
        out = [BagMessage(stream, data, int(t))
               for data, t in zip(joint_state_cdrs(msg.header.frame_id, names, at, q), at, strict=True)]
        if urdf and len(at):
            tree = self._joint_tree(urdf)
            if not self.static_written:
                self.static_written = True
                fixed = tree.fixed_transforms()
                start = np.array([self.timeline.start_ns])
                out += [BagMessage(topics.TF_STATIC, data, self.timeline.start_ns)
                        for data in tf_message_cdrs(fixed[0], start, fixed[1], fixed[2])] if fixed[0] else []
            joints, translations, rotations = tree.moving_transforms(names, q)
            out += [BagMessage(topics.TF, data, int(t))
                    for data, t in zip(tf_message_cdrs(joints, at, translations, rotations), at, strict=True)]
        return msg, out
