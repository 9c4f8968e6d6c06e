"""A robot as a kinematic tree, read from an MJCF or URDF file through MuJoCo's compiler.

``Robot`` is static structure (hashable: a jitted function takes it as a static argument): the
frames of the tree in topological order, each a fixed placement in its parent's frame followed by
at most one joint (a MuJoCo body with several joints is a chain of frames, its inertia on the last),
the joints' names, types, axes and ranges, the moving bodies and gravity. The inertial parameters
are separate arrays (``Robot.inertials``, what a Monte Carlo perturbs): per moving body, in
Pinocchio's dynamic-parameter order, m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz,
about the body frame's origin in the body frame (kg, kg m, kg m^2).

Bodies welded to a moving parent are merged into it, as MuJoCo merges a URDF's fixed joints; bodies
welded to the world do not move and are left out. Fixed bases only: a free or ball joint is refused, and so
are tendons and equality constraints; MuJoCo's compiler itself refuses a moving body without mass or inertia,
naming it.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._dims import LEG


JOINT_TYPES = {2: "slide", 3: "hinge"}  # mujoco.mjtJoint: the joint types a Robot takes
_REFUSED = {0: "free", 1: "ball"}


@dataclasses.dataclass(frozen=True)
class Frame:
    """One step of the tree: a fixed placement (rot, pos) in the parent frame, then at most one joint."""

    parent: int  # the parent frame's index, -1 for the world
    pos: tuple  # (3,) m, the placement's origin in the parent frame
    rot: tuple  # (9,) the placement's axes in the parent frame, row-major (3, 3)
    joint: int = -1  # the joint's index in q, -1 for none
    kind: str = ""  # "hinge" or "slide"
    axis: tuple = (0.0, 0.0, 1.0)  # (3,) unit axis in this frame
    anchor: tuple = (0.0, 0.0, 0.0)  # (3,) m, a point on a hinge's axis, in this frame


@dataclasses.dataclass(frozen=True)
class Robot:
    """A fixed-base kinematic tree of hinge and slide joints (see the module docstring)."""

    name: str
    frames: tuple  # Frame, topological order
    joint_names: tuple  # the order of q
    joint_ranges: tuple  # ((lower, upper), ...) rad or m; (-inf, inf) where unlimited
    body_names: tuple  # the moving bodies, the rows of ``inertials``
    body_frames: tuple  # each body's frame index: its inertia is on that frame
    body_parents: tuple  # each body's parent body, -1 for the world
    gravity: tuple  # (3,) m/s^2, in the world frame
    inertials_: tuple = dataclasses.field(repr=False, default=())  # (nbody, 10), nested tuples

    @property
    def nv(self) -> int:
        return len(self.joint_names)

    @property
    def nbody(self) -> int:
        return len(self.body_names)

    @property
    def joint_types(self) -> tuple:
        by_joint = {f.joint: f.kind for f in self.frames if f.joint >= 0}
        return tuple(by_joint[j] for j in range(self.nv))

    def inertials(self, dtype=None) -> jnp.ndarray:
        """The file's inertial parameters, (nbody, 10) in kg, kg m, kg m^2 (Pinocchio's order)."""
        return jnp.asarray(np.array(self.inertials_, np.float64), dtype)

    def digest(self) -> str:
        """A short hash of the structure (frames, joints, ranges, bodies, gravity): two robots share it only if
        they are the same tree."""
        import hashlib
        return hashlib.sha256(repr(self).encode()).hexdigest()[:16]

    def params(self, dtype=None, pi=None) -> "RobotParams":
        """The robot with inertials pi (nbody, 10) (default the file's) as the loop takes a plant or a model:
        what ``LegParams`` is to the leg."""
        return RobotParams(self, self.inertials(dtype) if pi is None else jnp.asarray(pi, dtype))

    @classmethod
    def from_file(cls, path) -> "Robot":
        """The robot of an MJCF (.xml) or URDF (.urdf) file, compiled by MuJoCo. A URDF's visual and collision
        elements are dropped first, so its meshes need not exist, and so are its mimic tags: a mimicking joint
        is a joint of its own, as in Pinocchio's default model of the file."""
        import mujoco
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"path = {str(path)!r}: no such file; expected an MJCF (.xml) or URDF (.urdf) file")
        if path.suffix.lower() == ".urdf":
            root = ET.parse(path).getroot()
            for parent in root.iter():
                for child in [c for c in parent if c.tag in ("visual", "collision", "mimic")]:
                    parent.remove(child)
            model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        else:
            model = mujoco.MjModel.from_xml_path(str(path))
        return cls.from_mujoco(model, name=path.stem)

    @classmethod
    def from_mujoco(cls, model, name: str = "") -> "Robot":
        """The robot of a compiled ``mujoco.MjModel`` (ValueError naming what it cannot take)."""
        return _from_mujoco(model, name)

    @classmethod
    def leg(cls, p=None) -> "Robot":
        """The paper's leg of ``LegParams`` p (default ``LegParams.default()``) as a robot: its MJCF
        (``jaxleg.mjx.to_mjcf``) compiled, joints in the order of q, bodies "upper" and "lower", inertials
        ``inertial_parameters(p)`` as (2, 10)."""
        import mujoco

        from jaxleg._mjcf import to_mjcf
        from jaxleg._params import LegParams
        p = LegParams.default() if p is None else p
        return cls.from_mujoco(mujoco.MjModel.from_xml_string(to_mjcf(p)), name="leg")


_LEG_AXES = ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # hip z, -y, x; knee y
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # a Frame's rot with no rotation


def leg_tree(p) -> Robot:
    """The tree the paper's leg of ``LegParams`` p runs on: ``Robot.leg(p)``'s structure (tested equal), written
    out without MuJoCo so that p's upper-link length and gravity may be traced values. The hip's three hinges
    (z, -y, x: R1 = Rz(q1) Ry(-q2) Rx(q3)) are frames 0-2 at the origin, the upper link's inertia on frame 2;
    the knee (about y) is frame 3 at (0, 0, L1) in it, the lower link's inertia on it. Where p is traced the
    frames hold tracers: such a robot is for use inside the trace, not a static argument."""
    from jaxleg._mjcf import JOINT_NAMES
    origin, knee = (0.0, 0.0, 0.0), (0.0, 0.0, p.upper_length)
    frames = tuple(Frame(j - 1, knee if j == 3 else origin, _IDENTITY, j, "hinge", axis)
                   for j, axis in enumerate(_LEG_AXES))
    return Robot("leg", frames, JOINT_NAMES, ((-np.inf, np.inf),) * LEG.joints, LEG.body_names, (2, 3), (-1, 0),
                 tuple(p.gravity[i] for i in range(3)))


def _name(model, kind, index: int) -> str:
    import mujoco
    return mujoco.mj_id2name(model, getattr(mujoco.mjtObj, kind), index) or f"{kind[6:].lower()} {index}"


def _check(model) -> None:
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in _REFUSED:
            raise ValueError(f"joint {_name(model, 'mjOBJ_JOINT', j)!r} is a {_REFUSED[int(model.jnt_type[j])]} "
                             "joint; expected hinge and slide joints only (fixed bases: a floating base is out "
                             "of scope)")
    for count, what in ((model.ntendon, "tendons"), (model.neq, "equality constraints")):
        if count:
            raise ValueError(f"the model has {count} {what}; expected none (a tree of joints only)")


def _body_inertial(model, b: int) -> np.ndarray:
    """Body b's (10,) parameters about its frame's origin in its frame, from MuJoCo's principal form."""
    import mujoco
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[b])
    rot = rot.reshape(3, 3)
    mass, com = float(model.body_mass[b]), np.array(model.body_ipos[b], float)
    i_com = rot @ np.diag(model.body_inertia[b]) @ rot.T
    return inertial_about(mass, com, i_com)


def inertial_about(mass: float, com: np.ndarray, i_com: np.ndarray) -> np.ndarray:
    """(10,) parameters of a body of mass kg, CoM com (3,) m and inertia i_com (3, 3) kg m^2 about the CoM, all
    in the frame they are taken about (its origin)."""
    i_o = i_com + mass * (com @ com * np.eye(3) - np.outer(com, com))
    return np.array([mass, *(mass * com), i_o[0, 0], i_o[0, 1], i_o[1, 1], i_o[0, 2], i_o[1, 2], i_o[2, 2]])


def about_com(pi: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``inertial_about``'s inverse: a body's (10,) as its mass kg, CoM (3,) m and inertia about the CoM (3, 3)
    kg m^2 (a massless body's CoM at the origin)."""
    mass, first = float(pi[0]), np.asarray(pi[1:4], float)
    com = first / mass if mass > 0 else np.zeros(3)
    i_o = np.array([[pi[4], pi[5], pi[7]], [pi[5], pi[6], pi[8]], [pi[7], pi[8], pi[9]]], float)
    return mass, com, i_o - mass * (com @ com * np.eye(3) - np.outer(com, com))


def moved_inertial(pi: np.ndarray, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """A body's (10,) parameters taken about another frame, in which its frame has axes rot and origin pos."""
    mass, com, i_com = about_com(pi)
    return inertial_about(mass, pos + rot @ com, rot @ i_com @ rot.T)


def _from_mujoco(model, name: str) -> Robot:
    import mujoco
    _check(model)
    frames, body_frame, owner = [], {}, {}  # owner: MuJoCo body -> the moving body its inertia joins
    names, parents, inertials, ranges = [], [], [], []
    dof = 0
    for b in range(1, model.nbody):
        parent = int(model.body_parentid[b])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.body_quat[b])
        pos = np.array(model.body_pos[b], float)
        joints = range(int(model.body_jntadr[b]), int(model.body_jntadr[b]) + int(model.body_jntnum[b]))
        if not joints:
            if parent in owner:  # welded to a moving body: its inertia joins that body's
                target = owner[parent]
                placement = _placement(model, b, body_frame)
                inertials[target] = inertials[target] + moved_inertial(_body_inertial(model, b), *placement)
                owner[b] = target
            continue  # welded to the world: it does not move
        frame_parent = body_frame.get(parent, -1)
        for k, j in enumerate(joints):
            kind = JOINT_TYPES[int(model.jnt_type[j])]
            placement = (tuple(pos), tuple(rot)) if k == 0 else ((0.0, 0.0, 0.0), _IDENTITY)
            frames.append(Frame(frame_parent, placement[0], placement[1], dof, kind,
                                tuple(float(x) for x in model.jnt_axis[j]), tuple(float(x) for x in model.jnt_pos[j])))
            frame_parent = len(frames) - 1
            limited = bool(model.jnt_limited[j]) if hasattr(model, "jnt_limited") else bool(model.jnt_range[j].any())
            ranges.append(tuple(float(x) for x in model.jnt_range[j]) if limited else (-np.inf, np.inf))
            names.append(_name(model, "mjOBJ_JOINT", j))
            dof += 1
        body_frame[b] = frame_parent
        owner[b] = len(parents)
        parents.append(owner.get(parent, -1))
        inertials.append(_body_inertial(model, b))
    bodies = [b for b in range(1, model.nbody) if b in body_frame]  # MuJoCo's compiler refused massless ones
    return Robot(name, tuple(frames), tuple(names), tuple(ranges), tuple(_name(model, "mjOBJ_BODY", b) for b in bodies),
                 tuple(body_frame[b] for b in bodies), tuple(parents), tuple(float(x) for x in model.opt.gravity),
                 tuple(tuple(float(x) for x in row) for row in inertials))


def _placement(model, b: int, body_frame: dict):
    """The welded body b's frame in the frame of the moving body it joins: (rot (3, 3), pos (3,))."""
    import mujoco
    rot, pos = np.eye(3), np.zeros(3)
    while b not in body_frame:  # up through the welded bodies
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, model.body_quat[b])
        rot, pos = r.reshape(3, 3) @ rot, r.reshape(3, 3) @ pos + model.body_pos[b]
        b = int(model.body_parentid[b])
    return rot, pos


def joints_of(p) -> int:
    """nv of a ``RobotParams``' robot, else the leg's 4 joints."""
    return p.robot.nv if isinstance(p, RobotParams) else LEG.joints


@jax.tree_util.register_pytree_node_class
class RobotParams:
    """A robot's inertial parameters on its static structure: ``pi`` (..., nbody, 10) kg, kg m, kg m^2 (leading
    axes: a batch of robots) is the pytree's one leaf, ``robot`` its static part."""

    def __init__(self, robot: Robot, pi):
        self.robot, self.pi = robot, pi

    def tree_flatten(self):
        return (self.pi,), self.robot

    @classmethod
    def tree_unflatten(cls, robot, leaves):
        return cls(robot, *leaves)

    @property
    def mass(self):
        """(..., nbody) kg."""
        return self.pi[..., 0]

    @property
    def batch_shape(self) -> tuple:
        return tuple(jnp.shape(self.pi)[:-2])

    def __repr__(self) -> str:
        return f"RobotParams({self.robot.name!r}, pi of shape {jnp.shape(self.pi)})"
