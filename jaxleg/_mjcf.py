"""MJCF export: the same leg as a MuJoCo model."""

from __future__ import annotations

import numpy as np

from jaxleg._params import LegParams

JOINT_NAMES = ("hip_z", "hip_y", "hip_x", "knee")


def vec(values) -> str:
    """Numbers as MJCF writes them: space-separated, each exact (repr)."""
    return " ".join(repr(float(v)) for v in np.ravel(values))


def check_plant_rate(timestep: float, integrator: str) -> None:
    if not timestep > 0:
        raise ValueError(f"timestep = {timestep!r}; expected a positive number of seconds")
    if integrator not in ("Euler", "RK4", "implicit", "implicitfast"):
        raise ValueError(f"integrator = {integrator!r}; expected Euler, RK4, implicit or implicitfast")


def _inertial(p: LegParams, link: int) -> str:
    i = np.asarray(p.inertia[link], dtype=np.float64)
    full = [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]
    return (f'<inertial pos="{vec(p.com[link])}" mass="{float(p.mass[link])!r}" '
            f'fullinertia="{vec(full)}"/>')


def to_mjcf(p: LegParams, timestep: float = 0.001, integrator: str = "RK4") -> str:
    """MJCF text of the leg for MuJoCo (and MJX).

    One body holds the three hip hinges at the origin, with axes z, -y and x in
    that order (MuJoCo composes a body's joints left to right, so the body turns
    by Rz(q1) Ry(-q2) Rx(q3), the paper's R1); its child at (0, 0, L_upper)
    holds the knee hinge about y. Inertials come from p; each joint has a motor
    of unit gear (ctrl is joint torque, N m); no damping, armature, limits or
    contacts. ``timestep`` is in s; ``integrator`` is a MuJoCo integrator name.
    Euler treats joint damping explicitly (``eulerdamp`` off), as the JAX plant does.
    """
    if p.batch_shape:
        raise ValueError(f"to_mjcf takes a single leg; got LegParams with batch shape {p.batch_shape}")
    check_plant_rate(timestep, integrator)
    upper, lower = float(p.upper_length), float(p.lower_length)
    motors = "\n    ".join(f'<motor name="{j}" joint="{j}" gear="1"/>' for j in JOINT_NAMES)
    return f"""<mujoco model="jaxleg">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{timestep!r}" integrator="{integrator}" gravity="{vec(p.gravity)}">
    <flag contact="disable" eulerdamp="disable"/>
  </option>
  <worldbody>
    <body name="upper" pos="0 0 0">
      {_inertial(p, 0)}
      <joint name="hip_z" type="hinge" axis="0 0 1"/>
      <joint name="hip_y" type="hinge" axis="0 -1 0"/>
      <joint name="hip_x" type="hinge" axis="1 0 0"/>
      <geom type="capsule" fromto="0 0 0 0 0 {upper!r}" size="0.03" mass="0" contype="0" conaffinity="0"/>
      <body name="lower" pos="0 0 {upper!r}">
        {_inertial(p, 1)}
        <joint name="knee" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 {lower!r}" size="0.025" mass="0" contype="0" conaffinity="0"/>
        <site name="tip" pos="0 0 {lower!r}"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    {motors}
  </actuator>
</mujoco>
"""
