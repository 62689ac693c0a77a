"""`build_ragdoll`: a MuJoCo ragdoll generated from a rig and its clips, through `mujoco.MjSpec`.

The method of the system we implement (Llobera et al., MIG'21): one body per kept rig joint,
placed at the joint; capsules between joints; horizontal capsules for the hips and spine;
boxes for the feet; mass from density x collider volume; degrees of freedom and limits from
the range of motion of the clips (`physanim_jax.ragdoll.dof`); PD position servos per axis.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from physanim_jax.errors import one_line
from physanim_jax.geometry import quat
from physanim_jax.ragdoll import dof
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.ragdoll.topology import Topology, analyse
from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, motion_fk

FLOOR = "floor"
# contype/conaffinity bits: the floor collides with every body; bodies with each other only
# when `self_collision` is on (bit 2).
_FLOOR_BITS = (1, 0)
_BODY_BITS = {False: (0, 1), True: (2, 3)}
_GEOM_TYPES = {"capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "box": mujoco.mjtGeom.mjGEOM_BOX}


COLLIDER_SIZES = {
    "capsule": "size = (radius, half-length of the cylinder between the two hemispheres), the cylinder along the"
    " collider frame's z axis (MuJoCo's capsule: total length 2 (half-length + radius))",
    "sphere": "size = (radius)",
    "box": "size = half extents along the collider frame's x, y, z",
}
"""What a `Collider`'s size holds per kind (the sidecar states it)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Collider:
    """One body's collider, in the body frame: "capsule", "sphere" or "box" (size as
    `COLLIDER_SIZES` says), centred at `pos`, its axis (capsule) or x, y, z (box) rotated by
    `quat` from the body frame."""

    kind: str
    pos: np.ndarray
    quat: np.ndarray
    size: np.ndarray

    def lowest_z(self, body_pos: np.ndarray, body_rot: np.ndarray) -> float:
        """World z of the collider's lowest point, with its body at (body_pos, body_rot)."""
        centre = body_pos + quat.rotate(body_rot, self.pos)
        rot = quat.mul(body_rot, self.quat)
        if self.kind == "box":
            corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * self.size
            return float((centre + quat.rotate(rot, corners))[:, 2].min())
        half = self.size[1] if self.kind == "capsule" else 0.0
        axis_z = abs(quat.rotate(rot, np.array([0.0, 0.0, 1.0]))[2])
        return float(centre[2] - half * axis_z - self.size[0])

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return float(8.0 * np.prod(self.size))
        r, h = self.size[0], self.size[1] if self.kind == "capsule" else 0.0
        return float(np.pi * r * r * 2.0 * h + 4.0 / 3.0 * np.pi * r**3)


@dataclasses.dataclass(frozen=True, eq=False)
class Ragdoll:
    """A generated ragdoll: the compiled model and the tables that tie it to the rig.

    Index spaces: J rig joints, K bodies (kept joints, body b is MuJoCo body `body_ids[b]`),
    H hinges (one actuator each, actuator h drives hinge h).

    Attributes:
      rig, config: what it was built from.
      model: the compiled `mujoco.MjModel` (convert with `mujoco.mjx.put_model`).
      xml: the MJCF text of the same model.
      topology: kept joints, parts, tips (`ragdoll.topology.Topology`).
      axes: [K, 3, 3] rows (swing1, swing2, twist) in each body's rest frame.
      rom: observed range and limits per body axis (`ragdoll.dof.RangeOfMotion`).
      rest_pos, rest_rot: [K, 3], [K, 4] each body's rest transform in its parent body.
      colliders: per body, its `Collider`.
      body_ids: [K] MuJoCo body ids.
      joint_body: [J] body index of each rig joint, -1 for pruned or merged joints.
      hinge_body, hinge_axis: [H] body index and axis (0 swing1, 1 swing2, 2 twist) per hinge.
      qpos_adr, dof_adr: [H] addresses of each hinge in qpos / qvel.
      lower, upper: [H] joint limits (radians).
      kp, kd, force_limit: [H] PD gains (N m / rad, N m s / rad) and torque limits (N m).
    """

    rig: Rig
    config: RagdollConfig
    model: mujoco.MjModel
    xml: str
    topology: Topology
    axes: np.ndarray
    rom: dof.RangeOfMotion
    rest_pos: np.ndarray
    rest_rot: np.ndarray
    colliders: tuple[Collider, ...]
    body_ids: np.ndarray
    joint_body: np.ndarray
    hinge_body: np.ndarray
    hinge_axis: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    force_limit: np.ndarray

    @property
    def num_bodies(self) -> int:
        return len(self.body_ids)

    @property
    def num_dof(self) -> int:
        """Actuated degrees of freedom (hinges); the root's free joint adds 6 more."""
        return len(self.hinge_body)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(self.rig.joint_names[j] for j in self.topology.kept)

    @property
    def body_masses(self) -> np.ndarray:
        return np.asarray(self.model.body_mass[self.body_ids])

    @property
    def total_mass(self) -> float:
        return float(self.body_masses.sum())

    @property
    def hinge_names(self) -> tuple[str, ...]:
        return tuple(hinge_name(self.body_names[b], a) for b, a in zip(self.hinge_body, self.hinge_axis))

    @property
    def observed_bodies(self) -> tuple[int, ...]:
        """Body indices observed by the policy: hips, hands, feet (their tips) and head."""
        return self.topology.observed


def hinge_name(body_name: str, axis: int) -> str:
    """The MuJoCo joint and actuator name of a body's hinge, e.g. "LeftKnee_swing1"."""
    return f"{body_name}_{dof.AXIS_NAMES[axis]}"


def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotation taking unit vector a to unit vector b."""
    c = np.cross(a, b)
    d = float(np.dot(a, b))
    if d < -1.0 + 1e-9:
        perp = np.eye(3)[np.argmin(np.abs(a))]
        axis = np.cross(a, perp)
        return quat.from_axis_angle(axis / np.linalg.norm(axis), np.pi)
    return quat.normalize(np.concatenate([[1.0 + d], c]))


def _capsule(start: np.ndarray, end: np.ndarray, radius: float) -> Collider:
    """A capsule whose total length (caps included) runs from start to end, in one frame."""
    v = end - start
    length = float(np.linalg.norm(v))
    axis = v / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    half = 0.5 * length - radius
    if half <= 1e-6:  # shorter than its own caps: a sphere between the two ends
        return Collider("sphere", 0.5 * (start + end), quat.IDENTITY.copy(), np.array([radius, 0.0, 0.0]))
    return Collider("capsule", 0.5 * (start + end), _rot_between(np.array([0.0, 0.0, 1.0]), axis), np.array([radius, half, 0.0]))


def stance_up(rig: Rig, topo: Topology, motions: Sequence[Motion], percentile: float = 30.0) -> dict[int, np.ndarray]:
    """Per foot body, the world up axis of its stance, in the rest pose's world frame: the median,
    in the body's own frame, of the up axis over the frames where its joint is in the lowest
    `percentile` % of its heights, taken back to the rest pose. Mocap rest poses (a T-pose) rarely
    hold the feet as they stand on the floor; a box built flat in the rest pose lands on an
    edge in every step."""
    fk = [motion_fk(rig, m) for m in motions]
    out = {}
    for b, j in enumerate(topo.kept):
        if topo.part[b] != "foot":
            continue
        heights = np.concatenate([pos[:, j, 2] for pos, _ in fk])
        ups = np.concatenate([quat.rotate(quat.conj(rot[:, j]), np.array([0.0, 0.0, 1.0])) for _, rot in fk])
        stance = heights <= np.percentile(heights, percentile)
        up = np.median(ups[stance], axis=0)  # robust to the odd kneel or tiptoe among them
        out[b] = quat.rotate(topo.rest_rot[j], up / np.linalg.norm(up))
    return out


def _colliders(topo: Topology, config: RagdollConfig, up: dict[int, np.ndarray] | None = None) -> list[Collider]:
    """Each body's collider by its part (see `RagdollConfig` for the rules); `up`: per foot body,
    the axis its box's sole faces away from (rest-pose world frame; default world +Z)."""
    out = []
    shoulder_span = float(topo.span[[b for b, p in enumerate(topo.part) if p == "spine"]].max(initial=0.0))
    torso_radius = max(config.torso_radius_fraction * shoulder_span, config.torso_min_radius_fraction * topo.height)
    foot_width = config.foot_width_fraction * topo.height
    for b, j in enumerate(topo.kept):
        w_rot, w_pos = topo.rest_rot[j], topo.rest_pos[j]
        to_local = quat.conj(w_rot)

        def local(p):
            return quat.rotate(to_local, p - w_pos)

        tip = topo.tip[b]
        length = float(np.linalg.norm(tip - w_pos))
        part = topo.part[b]
        if part in ("root", "spine") and topo.span[b] > 0:
            if part == "root":
                hips = [c for c in range(len(topo.kept)) if topo.parent[c] == 0 and topo.part[c] == "leg"]
                centre = 0.5 * (w_pos + np.mean([topo.rest_pos[topo.kept[h]] for h in hips], axis=0))
            else:
                centre = 0.5 * (w_pos + tip)
            radius = max(torso_radius, 0.5 * length if part == "spine" else 0.0)
            half_span = 0.5 * max(topo.span[b], 2.0 * radius) * topo.lateral[b]
            cap = _capsule(local(centre - half_span), local(centre + half_span), radius)
        elif part == "foot":
            d = tip - w_pos
            z = np.array([0.0, 0.0, 1.0]) if up is None else up[b]
            x = d - np.dot(d, z) * z  # forward, in the sole's plane
            x = x / max(np.linalg.norm(x), 1e-9)
            is_heel = topo.part[topo.parent[b]] != "foot"
            heel = 0.5 * foot_width if is_heel else 0.0
            start = w_pos - heel * x
            end = w_pos + max(float(np.dot(d, x)), config.min_foot_length_fraction * topo.height) * x
            min_height = config.foot_height_fraction * topo.height if is_heel else config.min_foot_height
            height = max(w_pos[2] - topo.ground_z, min_height)
            centre = 0.5 * (start + end) - 0.5 * height * z  # the box hangs from the joint down to the sole
            box_rot = quat.from_matrix(np.stack([x, np.cross(z, x), z], axis=1))
            size = np.array([0.5 * np.linalg.norm(end - start), 0.5 * foot_width, 0.5 * height])
            cap = Collider("box", local(centre), quat.normalize(quat.mul(to_local, box_rot)), size)
        else:
            radius = config.radius if config.radius_rule == "fixed" else config.radius_fraction * length
            radius = max(radius, config.min_radius)
            if part == "head" and b not in topo.parent:
                radius = max(radius, config.head_radius_fraction * topo.height)
            cap = _capsule(np.zeros(3), local(tip), radius)
        out.append(cap)
    return out


def _subtree_inertia(model: mujoco.MjModel, data: mujoco.MjData, body: int, point: np.ndarray, axis: np.ndarray) -> float:
    """Moment of inertia (kg m^2) about the world line (point, axis) of `body`'s subtree, as posed in data."""
    total = 0.0
    for b in range(1, model.nbody):
        a = b
        while a > 0 and a != body:
            a = model.body_parentid[a]
        if a != body:
            continue
        rot = data.ximat[b].reshape(3, 3)  # the inertial frame: body_iquat is already in it
        local_axis = rot.T @ axis
        r = data.xipos[b] - point
        total += float(local_axis @ (model.body_inertia[b] * local_axis))
        total += float(model.body_mass[b] * (r @ r - (r @ axis) ** 2))
    return total


def build_ragdoll(rig: Rig, motions: Sequence[Motion], config: RagdollConfig = RagdollConfig()) -> Ragdoll:
    """Generate and compile the ragdoll of `rig`, its degrees of freedom read from `motions`.

    Raises `RigImportError` if there is no motion, a clip belongs to another rig, or MuJoCo
    refuses what the rig makes (one line naming the rig's file).
    """
    try:
        return _build(rig, motions, config)
    except RigImportError:
        raise
    except ValueError as e:  # MjSpec refuses an element as it is added, or the compile (NaN sizes, ...)
        raise RigImportError(rig.source or rig.name, f"MuJoCo refuses its ragdoll: {one_line(e)}") from None


def _build(rig: Rig, motions: Sequence[Motion], config: RagdollConfig) -> Ragdoll:
    """`build_ragdoll` itself; MuJoCo's ValueErrors pass through to it."""
    _check_motions(rig, motions)
    topo = analyse(rig, config)
    rest_pos, rest_rot = dof.rest_offsets(topo)
    h = dof.clip_rotations(topo, rest_rot, motions)
    axes = dof.body_axes(topo, h)
    rom = dof.range_of_motion(h, axes, config)
    colliders = _colliders(topo, config, stance_up(rig, topo, motions) if config.feet_from_stance else None)
    names = [rig.joint_names[j] for j in topo.kept]
    pos = _standing(topo, rest_pos, colliders)

    spec = _new_spec(rig.name, names, config)
    hinge_rows = _add_bodies(spec, names, topo, pos, rest_rot, axes, rom, colliders, config)
    # Gains need the masses, so compile once without actuators and measure the rest pose.
    model, data = _rest_pose(spec)
    if config.self_collision:
        _exclude_touching(spec, model, data)
    body_ids = np.array([_element_id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names])
    hinges = [hinge_name(names[b], a) for b, a in hinge_rows]
    kp, kd, force = _servo_gains(model, data, body_ids, hinge_rows, hinges, topo.extent, config)
    _add_actuators(spec, hinge_rows, hinges, kp, kd, force, rom, config)
    model, xml = _compile(spec)

    joint_ids = [_element_id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in hinges]
    hinge_body = np.array([b for b, _ in hinge_rows], int)
    hinge_axis = np.array([a for _, a in hinge_rows], int)
    return Ragdoll(
        rig=rig,
        config=config,
        model=model,
        xml=xml,
        topology=topo,
        axes=axes,
        rom=rom,
        rest_pos=rest_pos,
        rest_rot=rest_rot,
        colliders=tuple(colliders),
        body_ids=body_ids,
        joint_body=topo.body_of,
        hinge_body=hinge_body,
        hinge_axis=hinge_axis,
        qpos_adr=np.array([model.jnt_qposadr[j] for j in joint_ids], int),
        dof_adr=np.array([model.jnt_dofadr[j] for j in joint_ids], int),
        lower=rom.lower[hinge_body, hinge_axis],
        upper=rom.upper[hinge_body, hinge_axis],
        kp=np.array(kp),
        kd=np.array(kd),
        force_limit=np.array(force),
    )


def _check_motions(rig: Rig, motions: Sequence[Motion]) -> None:
    """RigImportError unless there is at least one motion and every one has the rig's joint count."""
    if not motions:
        raise RigImportError(rig.source, "no animation: the ragdoll's degrees of freedom come from at least one clip")
    for m in motions:
        if m.rotations.shape[1] != rig.num_joints:
            raise RigImportError(m.source, f"motion has {m.rotations.shape[1]} joints, the rig {rig.num_joints}")


def _standing(topo: Topology, rest_pos: np.ndarray, colliders: Sequence[Collider]) -> list[np.ndarray]:
    """Each body's position [3] in its parent, the root's lowered so that the rest pose stands on
    the floor: its lowest collider point at z = 0."""
    lowest = min(c.lowest_z(topo.rest_pos[j], topo.rest_rot[j]) for c, j in zip(colliders, topo.kept))
    return [rest_pos[b] - (np.array([0.0, 0.0, lowest]) if b == 0 else 0.0) for b in range(len(topo.kept))]


def _new_spec(model_name: str, names: Sequence[str], config: RagdollConfig) -> mujoco.MjSpec:
    """An MjSpec with the simulation options (implicitfast, radians) and the floor plane, named
    apart from every body's geom."""
    spec = mujoco.MjSpec()
    spec.modelname = model_name
    spec.option.timestep = config.timestep
    spec.option.iterations = config.solver_iterations
    spec.option.ls_iterations = config.ls_iterations
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    spec.compiler.degree = False
    # Body geoms take their joints' names, so the floor's must differ from all of them.
    floor_name = next(FLOOR + "_" * k for k in range(len(names) + 1) if FLOOR + "_" * k not in names)
    floor = spec.worldbody.add_geom(name=floor_name, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05])
    floor.contype, floor.conaffinity = _FLOOR_BITS
    floor.friction = [config.friction, 0.005, 0.0001]
    return spec


def _add_bodies(
    spec: mujoco.MjSpec,
    names: Sequence[str],
    topo: Topology,
    pos: Sequence[np.ndarray],
    rest_rot: np.ndarray,
    axes: np.ndarray,
    rom: dof.RangeOfMotion,
    colliders: Sequence[Collider],
    config: RagdollConfig,
) -> list[tuple[int, int]]:
    """Add the body tree to `spec`: per body (at `pos`, `rest_rot` in its parent) the root's free
    joint or its kept hinges, its collider geom, and a contact exclusion with its parent.
    Returns the (body, axis) of every hinge, in the order added."""
    contype, conaffinity = _BODY_BITS[config.self_collision]
    bodies = []
    hinge_rows = []
    for b in range(len(topo.kept)):
        parent = spec.worldbody if topo.parent[b] < 0 else bodies[topo.parent[b]]
        body = parent.add_body(name=names[b], pos=pos[b], quat=rest_rot[b])
        if b == 0:
            body.add_freejoint(name="root")
        for a in range(3):
            if rom.kept[b, a]:
                body.add_joint(
                    name=hinge_name(names[b], a),
                    type=mujoco.mjtJoint.mjJNT_HINGE,
                    axis=axes[b, a],
                    range=[rom.lower[b, a], rom.upper[b, a]],
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    armature=config.armature,
                )
                hinge_rows.append((b, a))
        c = colliders[b]
        geom = body.add_geom(
            name=names[b],
            type=_GEOM_TYPES[c.kind],
            pos=c.pos,
            quat=c.quat,
            size=c.size,
            density=config.density,
        )
        geom.contype, geom.conaffinity = contype, conaffinity
        geom.friction = [config.friction, 0.005, 0.0001]
        bodies.append(body)
        if topo.parent[b] >= 0:
            spec.add_exclude(bodyname1=names[topo.parent[b]], bodyname2=names[b])
    return hinge_rows


def _rest_pose(spec: mujoco.MjSpec) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The spec compiled as it stands, and its data after mj_forward in the rest pose (qpos0)."""
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _exclude_touching(spec: mujoco.MjSpec, model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Exclude from contact every pair of bodies (not parent and child) that touch in the rest
    pose (`data` after mj_forward). Wide torso colliders reach past their children: such pairs
    would start in deep contact, so they never collide (like parent and child)."""
    touching = {tuple(sorted(int(model.geom_bodyid[g]) for g in data.contact[i].geom)) for i in range(data.ncon)}
    for a, b in sorted(touching):
        if a > 0 and b > 0 and model.body_parentid[b] != a:
            spec.add_exclude(bodyname1=model.body(a).name, bodyname2=model.body(b).name)


def _servo_gains(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    body_ids: np.ndarray,
    hinge_rows: Sequence[tuple[int, int]],
    hinges: Sequence[str],
    extent: float,
    config: RagdollConfig,
) -> tuple[list[float], list[float], list[float]]:
    """Per hinge, (kp, kd, force limit) from the rest pose's subtree inertia about its axis:
    kp = omega^2 I, kd = 2 zeta omega I, force = kp * max_torque_angle, capped in proportion
    to the character's weight times its `extent`."""
    kp, kd, force = [], [], []
    total_mass = float(model.body_mass[body_ids].sum())
    # The size is the extent, not the height, so a rig lying flat still gets usable limits.
    torque_cap = config.torque_cap_fraction * total_mass * 9.81 * extent
    # The stiffness floor as an inertia floor (kp = omega^2 I), so damping keeps ratio zeta.
    com_height = float(data.subtree_com[body_ids[0], 2])
    min_inertia = max(config.min_inertia, config.min_stiffness_fraction * total_mass * 9.81 * com_height / config.omega**2)
    for (b, _), name in zip(hinge_rows, hinges):
        jid = _element_id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        inertia = max(_subtree_inertia(model, data, body_ids[b], data.xanchor[jid], data.xaxis[jid]), min_inertia)
        kp.append(config.omega**2 * inertia)
        kd.append(2.0 * config.zeta * config.omega * inertia)
        force.append(min(kp[-1] * config.max_torque_angle, torque_cap))
    return kp, kd, force


def _add_actuators(
    spec: mujoco.MjSpec,
    hinge_rows: Sequence[tuple[int, int]],
    hinges: Sequence[str],
    kp: Sequence[float],
    kd: Sequence[float],
    force: Sequence[float],
    rom: dof.RangeOfMotion,
    config: RagdollConfig,
) -> None:
    """One position servo per hinge (its gains, ctrl range = its limits, force range +-force),
    and the armature that keeps each servo stable at the timestep."""
    for (b, a), name, p, d, f in zip(hinge_rows, hinges, kp, kd, force):
        spec.joint(name).armature = max(config.armature, p * (config.timestep / config.max_servo_omega_dt) ** 2)
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=p, kv=d)
        act.ctrlrange = [rom.lower[b, a], rom.upper[b, a]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-f, f]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE


def _element_id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    """The id of element `name`; ValueError where MuJoCo has none, instead of its -1, which
    indexes the last element (observations and written animation would use the wrong joint)."""
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise ValueError(f"the compiled model has no {kind.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return i


def _compile(spec: mujoco.MjSpec) -> tuple[mujoco.MjModel, str]:
    """The final model and its MJCF text; the model is compiled from that text."""
    spec.compile()
    xml = spec.to_xml()
    # Checkpoints and sidecars carry the MJCF text, whose numbers MuJoCo's writer rounds to six
    # significant digits. Training on the text's model, not the spec's, means an engine loading
    # the sidecar's MJCF simulates what was trained: a falling ragdoll is chaotic, and the spec's
    # model drifted from the text's by 4.5e-2 in qpos within 2 s (2.5e-6 with the text's model).
    # The timestep stays exact (1/120 has no six-digit form); the sidecar's timing states it.
    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.timestep = spec.option.timestep
    return model, xml
