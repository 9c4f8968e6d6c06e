import mujoco
import numpy as np
import pytest

import jaxleg
from helpers import random_leg


def test_mjcf_loads_with_the_legs_inertials_and_joint_layout():
    p = random_leg(4)
    model = mujoco.MjModel.from_xml_string(jaxleg.mjx.to_mjcf(p, timestep=0.002))
    assert model.nq == model.nv == model.nu == 4
    assert model.opt.timestep == 0.002
    assert [model.joint(i).name for i in range(4)] == list(jaxleg.mjx.JOINT_NAMES)
    np.testing.assert_allclose(model.jnt_axis, [[0, 0, 1], [0, -1, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(model.body_mass[1:], p.mass, rtol=1e-15)
    np.testing.assert_allclose(model.body_ipos[1:], p.com, atol=1e-15)
    np.testing.assert_allclose(model.opt.gravity, p.gravity)


def test_mjcf_rejects_bad_arguments():
    p = jaxleg.LegParams.default()
    with pytest.raises(ValueError, match="timestep"):
        jaxleg.mjx.to_mjcf(p, timestep=0.0)
    with pytest.raises(ValueError, match="integrator"):
        jaxleg.mjx.to_mjcf(p, integrator="midpoint")
