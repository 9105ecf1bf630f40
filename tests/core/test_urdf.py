"""The URDF published on /robot_description describes the same chain as the model the rollouts use."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from incision_planner.core.chain import ToolChain
from incision_planner.core.robots import RobotSpec
from incision_planner.core.urdf import chain_urdf


@pytest.mark.parametrize("robot", [RobotSpec(), RobotSpec.panda()], ids=["kuka_lwr4plus", "panda"])
def test_urdf_round_trips_the_chain(robot: RobotSpec) -> None:
    chain = ToolChain(robot)
    model = pin.buildModelFromXML(chain_urdf(chain))
    data = model.createData()
    names = [model.names[j] for j in range(1, model.njoints)]
    assert names == chain.joint_names  # the JointState names the workers publish
    tip = model.getFrameId("tool_tip")
    for q in np.random.default_rng(4).uniform(-1.5, 1.5, (10, chain.dof)):
        pin.framesForwardKinematics(model, data, q)
        state = chain.kinematics(q)
        np.testing.assert_allclose(data.oMf[tip].translation, state.p_e, atol=1e-12)
        np.testing.assert_allclose(data.oMf[tip].rotation, state.R_e, atol=1e-12)
    np.testing.assert_allclose(model.lowerPositionLimit[:chain.n], chain.lower_limits[:chain.n])
