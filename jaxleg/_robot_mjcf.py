"""MJCF export of a ``Robot``: the tree with given inertials as a MuJoCo model (MuJoCo C, MJX, ``mujoco.rollout``)."""

from __future__ import annotations

import numpy as np

from jaxleg._mjcf import check_plant_rate, vec as _vec
from jaxleg._robot import _IDENTITY, Robot, about_com


def _quat(rot: tuple) -> str:
    import mujoco
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, np.float64))
    return _vec(quat)


def _inertial(pi_body: np.ndarray) -> str:
    """The body's <inertial>: its (10,) about the frame's origin, taken to the CoM."""
    mass, com, i_com = about_com(pi_body)
    full = [i_com[0, 0], i_com[1, 1], i_com[2, 2], i_com[0, 1], i_com[0, 2], i_com[1, 2]]
    return f'<inertial pos="{_vec(com)}" mass="{mass!r}" fullinertia="{_vec(full)}"/>'


def _chains(robot: Robot) -> list[list[int]]:
    """Each body's frames from the one after its parent body's frame down to its own, in order."""
    parent_frame = [-1 if p < 0 else robot.body_frames[p] for p in robot.body_parents]
    chains = []
    for b, last in enumerate(robot.body_frames):
        chain, f = [], last
        while f != parent_frame[b]:
            chain.append(f)
            f = robot.frames[f].parent
        chain.reverse()
        later = [robot.frames[f] for f in chain[1:]]
        if any(fr.pos != (0.0, 0.0, 0.0) or fr.rot != _IDENTITY or fr.joint < 0 for fr in later):
            raise ValueError(f"robot {robot.name!r}, body {robot.body_names[b]!r}: a placement between two of its "
                             "joints; expected the joints of one MuJoCo body (as Robot.from_mujoco builds them)")
        chains.append(chain)
    return chains


def robot_mjcf(robot: Robot, pi=None, timestep: float = 0.001, integrator: str = "RK4") -> str:
    """MJCF text of the robot with inertials pi (nbody, 10) (default the robot's own): one body per moving body,
    its joints in the order of q, a motor of unit gear per joint (ctrl is joint torque or force), gravity as the
    robot's; no damping, armature, limits or contacts, as the JAX plant. ``timestep`` in s, ``integrator`` a
    MuJoCo integrator name. MuJoCo numbers these bodies 1..nbody in the robot's order."""
    check_plant_rate(timestep, integrator)
    pi = np.asarray(robot.inertials(np.float64) if pi is None else pi, np.float64)
    if pi.shape != (robot.nbody, 10):
        raise ValueError(f"pi of shape {pi.shape}; expected ({robot.nbody}, 10), one robot's inertials")
    chains = _chains(robot)
    children = {b: [c for c, p in enumerate(robot.body_parents) if p == b] for b in range(-1, robot.nbody)}

    def body(b: int, indent: str) -> str:
        first = robot.frames[chains[b][0]]
        joints = "".join(
            f'\n{indent}  <joint name="{robot.joint_names[fr.joint]}" type="{fr.kind}" axis="{_vec(fr.axis)}" '
            f'pos="{_vec(fr.anchor)}"/>' for fr in (robot.frames[f] for f in chains[b]))
        inner = "".join(body(c, indent + "  ") for c in children[b])
        return (f'\n{indent}<body name="{robot.body_names[b]}" pos="{_vec(first.pos)}" quat="{_quat(first.rot)}">'
                f'\n{indent}  {_inertial(pi[b])}{joints}{inner}\n{indent}</body>')

    motors = "".join(f'\n    <motor name="{j}" joint="{j}" gear="1"/>' for j in robot.joint_names)
    return f"""<mujoco model="{robot.name}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{timestep!r}" integrator="{integrator}" gravity="{_vec(robot.gravity)}">
    <flag contact="disable" eulerdamp="disable"/>
  </option>
  <worldbody>{"".join(body(b, "    ") for b in children[-1])}
  </worldbody>
  <actuator>{motors}
  </actuator>
</mujoco>
"""
