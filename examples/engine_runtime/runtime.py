"""An engine-side reference runtime for an exported physanim-jax policy.

Reads only `policy.onnx` and its sidecar `policy.json` (the MJCF is inside the sidecar) and runs
the policy closed loop on MuJoCo: the reference character plays the sidecar's clip, the
observation is built from the sidecar's `observation.layout` rows, and the action goes through
`action.smoothing`, `action.targets` and `timing.substeps` physics steps, in `step_order`.

It imports only numpy, mujoco, onnxruntime and the standard library: it is the specification an
engine integrator ports to C# or C++. Each block names the sidecar fields it implements.

    python runtime.py policy.json --seconds 4 --out qpos.npy
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import onnxruntime as ort


def yaw_matrix(h: float) -> np.ndarray:
    """observation.quantities.yaw_matrix: Y(h), a rotation about world +Z."""
    c, s = math.cos(h), math.sin(h)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(w, x, y, z) quaternion product a * b (conventions.quaternion)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip


class Character:
    """One character's observation.quantities, read from a MuJoCo state whose kinematics
    (mj_kinematics, mj_comPos, mj_comVel) are current."""

    def __init__(self, rt: Runtime, data: mujoco.MjData):
        m, ids = rt.model, rt.body_ids
        # body_position: the body frame origins (xpos); root_rotation: xmat of the root.
        self.body_pos = data.xpos[ids].copy()
        self.root_rot = data.xmat[ids[0]].reshape(3, 3).copy()
        # body_velocity: world linear velocity at each body's origin (mj_objectVelocity, XBODY);
        # com_velocity uses the velocity at each body's centre of mass (BODY: the inertial frame).
        vel = np.zeros(6)
        self.body_vel = np.zeros((len(ids), 3))
        com_vel = np.zeros((len(ids), 3))
        for k, b in enumerate(ids):
            mujoco.mj_objectVelocity(m, data, mujoco.mjtObj.mjOBJ_XBODY, b, vel, 0)
            self.body_vel[k] = vel[3:]
            if k == 0:
                self.root_ang_vel = vel[:3].copy()  # root_angular_velocity (world)
            mujoco.mj_objectVelocity(m, data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
            com_vel[k] = vel[3:]
        # com, com_velocity: mass-weighted over ragdoll.bodies[].mass (the MJCF's masses).
        w = rt.mass / rt.mass.sum()
        self.com = w @ data.xipos[ids]
        self.com_vel = w @ com_vel
        # heading: the root's yaw relative to its rest rotation (qpos0's root quaternion).
        rel = self.root_rot @ rt.root_rest.T
        self.heading = math.atan2(rel[1, 0], rel[0, 0])
        # hinge_angles, hinge_velocities: qpos / qvel at each action's joint.
        self.hinge_pos = data.qpos[rt.qpos_adr].copy()
        self.hinge_vel = data.qvel[rt.dof_adr].copy()

    # observation.quantities.character_frame
    def position(self, p: np.ndarray) -> np.ndarray:
        return (p - self.com) @ yaw_matrix(self.heading)

    def vector(self, v: np.ndarray) -> np.ndarray:
        return v @ yaw_matrix(self.heading)


class Runtime:
    """The policy, its ragdoll and its reference clips, from a sidecar (and the ONNX file it names)."""

    def __init__(self, sidecar: str | Path, trainer_precision: bool = True):
        """trainer_precision: round the simulation state to float32 after every control step, as
        the trainer does (physics.trainer_state_precision), to follow its trajectories longest."""
        path = Path(sidecar)
        self.side = side = json.loads(path.read_text(encoding="utf-8"))
        if side.get("format") != "physanim-jax policy" or side.get("version") != 6:
            raise ValueError(f"{path}: not a version 6 physanim-jax sidecar")
        controller = side["reference"]["controller"]["name"]
        if controller != "playback":  # reference.controller: this runtime plays the clips only
            raise ValueError(f"{path}: the policy was trained on the {controller} controller; this runtime plays clips (playback) only")
        onnx_path = path.with_name(side["model"])
        data = onnx_path.read_bytes()
        if hashlib.sha256(data).hexdigest() != side["model_sha256"]:  # model_sha256
            raise ValueError(f"{onnx_path}: its SHA-256 is not the sidecar's model_sha256")
        self.session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
        self.io = side["io"]
        self.trainer_precision = trainer_precision

        # ragdoll.mjcf, with physics.timestep: the exact physics_dt, not the XML's 6 digits.
        self.model = mujoco.MjModel.from_xml_string(side["ragdoll"]["mjcf"])
        self.model.opt.timestep = side["timing"]["physics_dt"]
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        self.substeps = int(side["timing"]["substeps"])  # timing.substeps
        m = self.model

        # ragdoll.bodies (observation.quantities.bodies): ids by name; the first is the root.
        names = [b["name"] for b in side["ragdoll"]["bodies"]]
        self.body_index = {n: k for k, n in enumerate(names)}
        self.body_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in names])
        self.mass = np.array([b["mass"] for b in side["ragdoll"]["bodies"]])
        self.root_rest = np.zeros(9)
        mujoco.mju_quat2Mat(self.root_rest, m.qpos0[3:7])
        self.root_rest = self.root_rest.reshape(3, 3)

        # action.layout: each action's qpos / qvel index, limits and gains. The indices, not the
        # layout's order: MuJoCo numbers joints depth first, which need not be the action order.
        act = side["action"]
        self.qpos_adr = np.array([a["qpos_index"] for a in act["layout"]])
        self.dof_adr = np.array([a["qvel_index"] for a in act["layout"]])
        f32 = np.float32
        self.lower = np.array([a["lower"] for a in act["layout"]], f32)
        self.upper = np.array([a["upper"] for a in act["layout"]], f32)
        self.feedforward = np.array([a["kd"] / a["kp"] for a in act["layout"]], f32)
        self.beta = f32(act["smoothing"]["beta"])
        self.motor = act["motor"]
        self.residual_scale = f32(act["residual_scale"])
        self.velocity_feedforward = bool(act["velocity_feedforward"])  # action.servo's qdot_reference term

        # reference.clips: float32 values, recovered exactly by the cast (reference.encoding).
        self.clips = [
            {
                "name": c["name"],
                "cyclic": c["cyclic"],
                "num_frames": c["num_frames"],
                "cycle": np.array(c["cycle"], f32).astype(np.float64),
                "qpos": np.array(c["qpos"], f32),
                "qvel": np.array(c["qvel"], f32),
            }
            for c in side["reference"]["clips"]
        ]
        self.layout = side["observation"]["layout"]
        self.n_obs = int(side["observation"]["size"])

    # ----- reference.playback -----

    def reference_pose(self, clip: int, frame: int, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """reference.playback.frame: (qpos, qvel) at the frame, the root moved by the SE(2) offset."""
        c = self.clips[clip]
        qpos = c["qpos"][frame].astype(np.float64)
        qvel = c["qvel"][frame].astype(np.float64)
        x, y, yaw = offset
        rot = yaw_matrix(yaw)[:2, :2]
        qpos[0:2] = rot @ qpos[0:2] + (x, y)
        qpos[3:7] = quat_mul(np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]), qpos[3:7])
        qvel[0:2] = rot @ qvel[0:2]
        return qpos, qvel

    def advance(self, clip: int, frame: int, offset: np.ndarray) -> tuple[int, np.ndarray]:
        """reference.playback.step: one frame on; a cyclic clip wraps and carries its root forward."""
        c = self.clips[clip]
        nxt = frame + 1
        if c["cyclic"] and nxt >= c["num_frames"] - 1:
            dx, dy, dyaw = c["cycle"]
            x, y, yaw = offset
            cs, sn = math.cos(yaw), math.sin(yaw)
            return 0, np.array([x + cs * dx - sn * dy, y + sn * dx + cs * dy, yaw + dyaw])
        return min(nxt, c["num_frames"] - 1), offset

    # ----- observation.layout -----

    def observe(self, sim: Character, ref: Character, desired: np.ndarray, flags: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The observation [N_obs]: each layout row's term (observation.definitions) at its start."""
        desired_ref = ref.vector(np.array([desired[0], desired[1], 0.0]))[:2]
        shared = {
            "kinematic_com_velocity": lambda: ref.vector(ref.com_vel),
            "simulated_com_velocity": lambda: sim.vector(sim.com_vel),
            "com_velocity_difference": lambda: ref.vector(ref.com_vel) - sim.vector(sim.com_vel),
            "desired_horizontal_velocity": lambda: desired_ref,
            "controller_flags": lambda: flags,
            "horizontal_velocity_difference": lambda: desired_ref - sim.vector(sim.com_vel)[:2],
            "previous_smoothed_actions": lambda: y,
            "simulated_root_up": lambda: sim.root_rot.T @ np.array([0.0, 0.0, 1.0]),
            "simulated_root_height": lambda: sim.body_pos[0, 2:3],
            "simulated_root_angular_velocity": lambda: sim.vector(sim.root_ang_vel),
            "simulated_hinge_angles": lambda: sim.hinge_pos,
            "simulated_hinge_velocities": lambda: sim.hinge_vel,
            "hinge_angle_difference": lambda: ref.hinge_pos - sim.hinge_pos,
            "reference_com_offset": lambda: sim.position(ref.com),
            "heading_difference": lambda: np.array([math.sin(ref.heading - sim.heading), math.cos(ref.heading - sim.heading)]),
        }
        per_body = {  # a per-body row's quantity, for its body (character frames: each its own)
            "position": lambda k: sim.position(sim.body_pos[k]),
            "velocity": lambda k: sim.vector(sim.body_vel[k]),
            "position_difference": lambda k: ref.position(ref.body_pos[k]) - sim.position(sim.body_pos[k]),
            "velocity_difference": lambda k: ref.vector(ref.body_vel[k]) - sim.vector(sim.body_vel[k]),
        }
        obs = np.zeros(self.n_obs, np.float32)
        for row in self.layout:
            if row["body"] is None:
                value = shared[row["name"]]()
            else:
                value = per_body[row["quantity"]](self.body_index[row["body"]])
            obs[row["start"] : row["start"] + row["size"]] = np.asarray(value, np.float64).reshape(-1)
        return obs

    # ----- action -----

    def initial_action(self, ref_hinges: np.ndarray) -> np.ndarray:
        """action.initial_action."""
        if self.motor == "absolute":
            mid, half = 0.5 * (self.lower + self.upper), 0.5 * (self.upper - self.lower)
            return np.clip((ref_hinges.astype(np.float32) - mid) / half, -1.0, 1.0).astype(np.float32)
        return np.zeros(len(self.lower), np.float32)

    def targets(self, y: np.ndarray, ref_hinges: np.ndarray) -> np.ndarray:
        """action.targets (float32, as the trainer computes them)."""
        if self.motor == "absolute":
            return 0.5 * (self.lower + self.upper) + y * 0.5 * (self.upper - self.lower)
        return np.clip(ref_hinges.astype(np.float32) + self.residual_scale * y, self.lower, self.upper)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """io: the model's io.action_output for one observation."""
        (out,) = self.session.run([self.io["action_output"]], {self.io["input"]: obs[None]})
        return out[0]

    # ----- step_order -----

    def _kinematics(self, data: mujoco.MjData) -> None:
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)
        mujoco.mj_comVel(self.model, data)

    def _reference(
        self, data: mujoco.MjData, clip: int, frame: int, offset: np.ndarray
    ) -> tuple[Character, np.ndarray, np.ndarray]:
        qpos, qvel = self.reference_pose(clip, frame, offset)
        data.qpos[:], data.qvel[:] = qpos, qvel
        self._kinematics(data)
        return Character(self, data), qpos, qvel

    def steps(self, clip: int = 0, start_frame: int = 0, steps: int = 120):
        """Each control step from the clip's start frame, in step_order, as a dict of what it
        computed (the test vectors' fields; qpos/qvel "after" the physics), after a first dict
        {"qpos": ..., "qvel": ...} of the start."""
        m = self.model
        sim_data, ref_data = mujoco.MjData(m), mujoco.MjData(m)
        frame, offset = start_frame, np.zeros(3)
        # start: the simulated ragdoll in the reference pose; y = action.initial_action.
        ref, qpos, qvel = self._reference(ref_data, clip, frame, offset)
        sim_data.qpos[:] = qpos.astype(np.float32) if self.trainer_precision else qpos
        sim_data.qvel[:] = qvel.astype(np.float32) if self.trainer_precision else qvel
        y = self.initial_action(qpos[self.qpos_adr])
        flags = np.zeros(2)  # observation.quantities.controller_flags
        obs = self.observe(ref, ref, qvel[0:2], flags, y)  # the first observation: ref for both
        yield {"qpos": sim_data.qpos.copy(), "qvel": sim_data.qvel.copy(), "initial_action": y}
        for _ in range(steps):
            a = self.act(obs)  # act
            frame, offset = self.advance(clip, frame, offset)  # advance the reference
            ref, ref_qpos, ref_qvel = self._reference(ref_data, clip, frame, offset)
            observed = obs
            y = (self.beta * np.clip(a, -1.0, 1.0) + (1 - self.beta) * y).astype(np.float32)  # smooth
            targets = self.targets(y, ref_qpos[self.qpos_adr])  # targets
            ctrl = targets
            if self.velocity_feedforward:  # action.servo with qdot_reference
                ctrl = ctrl + self.feedforward * ref_qvel[self.dof_adr].astype(np.float32)
            sim_data.ctrl[:] = ctrl
            for _ in range(self.substeps):  # physics
                mujoco.mj_step(m, sim_data)
            self._kinematics(sim_data)  # kinematics at the new state
            sim = Character(self, sim_data)
            if self.trainer_precision:  # physics.trainer_state_precision
                for field in (sim_data.qpos, sim_data.qvel, sim_data.act, sim_data.qacc_warmstart):
                    field[:] = field.astype(np.float32)
            obs = self.observe(sim, ref, ref_qvel[0:2], flags, y)  # observe
            yield {
                "observation": observed, "action": a, "smoothed_action": y, "targets": targets, "ctrl": ctrl,
                "reference_qpos": ref_qpos, "reference_qvel": ref_qvel,
                "qpos_after": sim_data.qpos.copy(), "qvel_after": sim_data.qvel.copy(),
            }  # fmt: skip

    def run(self, clip: int = 0, start_frame: int = 0, steps: int = 120) -> np.ndarray:
        """The simulated qpos [steps + 1, nq] per control step, from the clip's start frame."""
        trace = self.steps(clip, start_frame, steps)
        first = next(trace)
        return np.stack([first["qpos"], *(step["qpos_after"] for step in trace)])

    def check(self, vectors: str | Path) -> list[str]:
        """Compare this runtime with test vectors (`physanim export --vectors`), step by step:
        the first quantity over its tolerance per step, as lines (empty: the port agrees)."""
        v = json.loads(Path(vectors).read_text(encoding="utf-8"))
        if v.get("format") != "physanim-jax test vectors" or v.get("version") != 1:
            raise ValueError(f"{vectors}: not version 1 physanim-jax test vectors")
        if v["model_sha256"] != self.side["model_sha256"]:
            raise ValueError(f"{vectors}: made for another model (its model_sha256 is not the sidecar's)")
        trace = self.steps(v["clip_index"], v["start_frame"], v["steps"])
        first = next(trace)
        failures = []
        if np.abs(first["initial_action"] - np.asarray(v["initial_action"], np.float32)).max() > 0:
            failures.append("start: initial_action differs")
        fields = {"action": "action", "smoothed_action": "action", "targets": "ctrl", "ctrl": "ctrl",
                  "reference_qpos": "qpos", "reference_qvel": "qvel", "qpos_after": "qpos", "qvel_after": "qvel"}  # fmt: skip
        for row, mine in zip(v["rows"], trace, strict=True):
            tol, bad = row["tolerance"], []
            for name, kind in fields.items():
                error = float(np.abs(np.asarray(mine[name], np.float64) - np.asarray(row[name], np.float64)).max())
                if not error <= tol[kind]:  # NaN is off too
                    bad.append(f"{name} off by {error:.2e} (tolerance {tol[kind]:.1e})")
            for item in self.layout:
                part = mine["observation"][item["start"] : item["start"] + item["size"]]
                error = float(np.abs(np.asarray(part, np.float64) - np.asarray(row["observation"][item["name"]], np.float64)).max())
                if not error <= tol["observation"]:
                    bad.append(f"observation {item['name']} off by {error:.2e} (tolerance {tol['observation']:.1e})")
            if bad:
                failures.append(f"step {row['step']}: " + "; ".join(bad[:3]) + (f"; and {len(bad) - 3} more" if len(bad) > 3 else ""))
        return failures


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sidecar", help="policy.json (its ONNX file beside it)")
    p.add_argument("--clip", type=int, default=0)
    p.add_argument("--start-frame", type=int, default=0)
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--float64", action="store_true", help="keep the state in float64 (not the trainer's float32)")
    p.add_argument("--out", help="write the simulated qpos [T + 1, nq] here (.npy)")
    p.add_argument("--check", metavar="VECTORS", help="compare with test vectors (physanim export --vectors); exit 1 if off")
    args = p.parse_args(argv)
    rt = Runtime(args.sidecar, trainer_precision=not args.float64)
    if args.check:
        failures = rt.check(args.check)
        for line in failures[:20]:
            print(line)
        print(f"{len(failures)} step(s) off the test vectors" if failures else "matches the test vectors")
        raise SystemExit(1 if failures else 0)
    steps = int(round(args.seconds / rt.side["timing"]["control_dt"]))
    qpos = rt.run(args.clip, args.start_frame, steps)
    if args.out:
        np.save(args.out, qpos)
    print(f"{steps} control steps; final root position {qpos[-1, :3].round(4).tolist()}")


if __name__ == "__main__":
    main()
