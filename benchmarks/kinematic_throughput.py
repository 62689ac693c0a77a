"""The kinematic controllers' cost: motion matching's nearest-neighbour search alone, each
controller's step alone, and the full env step with each controller beside clip playback, on the
same character, batch and physics backend, all measured in one run.

  python benchmarks/kinematic_throughput.py [--envs 1024] [--steps 20] [--rounds 7] [--physics auto]
                                            [--rig RIG --motion CLIP ...]

Default character: the DeepMimic humanoid and its locomotion set (walk, run, walker_walk_forward,
walker_turn_left0, walker_turn_right0), bundled with the package. "Search" is one brute-force query per
env over the whole database (what a due search costs); "controller" is `KinematicController.step`
under its random input; "env" is `Batched(AutoReset(DReConEnv)).step`, whose reference features
come from a table for playback and from the pose's kinematics otherwise. Each is measured twice:
as the package runs it (a search only for the rows due one, a reset only for the rows that
ended: `batching.where_due`) and with every row doing both every step, as a plain `vmap` would
(a `cond` under vmap becomes a select), which is how the package ran before. The steered
controllers also run a third time with their reference pose's kinematics through the physics
backend ("engine kin", `EngineKinematicsEnv`), as before `ragdoll.kinematics` replaced it. The env steps take
zero actions, so episodes end sooner than in training (resets are more frequent).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from env_throughput import timed

from physanim_jax.assets import DEEPMIMIC_HUMANOID, LOCOMOTION_CLIPS, deepmimic_motion
from physanim_jax.env import AutoReset, Batched, DReConEnv, EnvConfig
from physanim_jax.env.features import features
from physanim_jax.kinematic import CONTROLLERS
from physanim_jax.kinematic.config import MatchingConfig
from physanim_jax.kinematic.motion_matching import build_database, matching_reset, query, search
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load


class EngineKinematicsEnv(DReConEnv):
    """The env as it was before `ragdoll.kinematics`: a blending controller's reference pose
    measured by the physics backend (for the C engine, a second batched callback per step)."""

    def reference_features(self, controller, pose=None):
        if self.controller.clip_frame is not None:
            return super().reference_features(controller, pose)
        qpos, qvel = self.controller.pose(controller) if pose is None else pose
        return features(self.tables, self.physics.kinematics(self.physics.init(qpos, qvel)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=20, help="control steps per timed scan")
    parser.add_argument("--rounds", type=int, default=7, help="timing rounds of the controller and env rows, each variant once per round")
    parser.add_argument("--physics", default="auto")
    parser.add_argument("--rig", default=str(DEEPMIMIC_HUMANOID))
    parser.add_argument("--motion", action="append", default=[])
    args = parser.parse_args()
    motions_paths = args.motion or [str(deepmimic_motion(c)) for c in LOCOMOTION_CLIPS]
    rig, motions = load(args.rig, motions_paths)
    ragdoll = build_ragdoll(rig, motions)
    n, steps = args.envs, args.steps
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}; rig {rig.name}, {len(motions)} clips; {n} envs; {steps} control steps per scan")

    envs = {k: DReConEnv(ragdoll, motions, EnvConfig(physics=args.physics, kinematic=k)) for k in CONTROLLERS}
    db = build_database(envs["playback"].library, ragdoll)
    states = jax.vmap(lambda k: matching_reset(db, k))(jax.random.split(jax.random.key(0), n))

    @jax.jit
    def searches(states):
        def one(s):
            return search(db, query(db, s), s.playback.clip, s.playback.frame, jnp.bool_(False), s.command.speed)[1]

        return jax.vmap(one)(states)

    _, t = timed(searches, states)
    db_rows = db.features.shape[0] * db.features.shape[1]
    print(f"motion-matching search: {n / t:,.0f} queries/s ({db_rows} database rows x {db.features.shape[2]} features, {1e3 * t:.2f} ms per {n}-env search)")

    # The reference pose's measurement alone, JAX against the engine, in alternating rounds
    # (this machine's speed drifts by more than the difference between whole env steps).
    sm = envs["state_machine"]
    qpos = jnp.asarray(np.resize(sm.library.qpos[0], (steps * n, sm.model.nq)).reshape(steps, n, -1), jnp.float32)
    qvel = jnp.asarray(np.resize(sm.library.qvel[0], (steps * n, sm.model.nv)).reshape(steps, n, -1), jnp.float32)
    measures = {"jax": sm.reference_features, "engine": EngineKinematicsEnv.reference_features.__get__(sm)}
    runs = {
        k: jax.jit(lambda q, v, f=f: jax.lax.scan(lambda c, x: (c, jax.vmap(lambda a, b: f(None, (a, b)).com)(*x)), 0.0, (q, v))[1])
        for k, f in measures.items()
    }
    rounds = {k: [] for k in runs}
    for k, f in runs.items():
        jax.block_until_ready(f(qpos, qvel))
    for _ in range(15):
        for k, f in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(qpos, qvel))
            rounds[k].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in rounds.items()}
    print(
        f"reference kinematics ({n} poses x {steps} steps, 15 alternating rounds, medians): JAX {1e3 * med['jax'] / steps:.2f} ms per step, "
        f"engine {1e3 * med['engine'] / steps:.2f} ms ({med['engine'] / med['jax']:.1f}x)",
        flush=True,
    )

    print("gathered: only the rows that ended reset and only the due rows search (`batching.where_due`, the default);")
    print("every row: every row resets and searches every step, then a select (`reset_share` and `batch_search_share` 1)")
    print("engine kin: gathered, with the reference pose's kinematics through the physics backend (how it ran before `ragdoll.kinematics`)")
    timed_rows = []
    for kind in CONTROLLERS:
        variants = (("gathered", None), ("every row", 1.0)) + ((("engine kin", None),) if kind != "playback" else ())
        for variant, share in variants:
            if variant == "engine kin":
                env = EngineKinematicsEnv(ragdoll, motions, EnvConfig(physics=args.physics, kinematic=kind))
            else:
                env = envs[kind] if share is None else DReConEnv(
                    ragdoll, motions, EnvConfig(physics=args.physics, kinematic=kind, matching=MatchingConfig(batch_search_share=share))
                )
            controller = env.controller
            refs = jax.vmap(controller.reset)(jax.random.split(jax.random.key(1), n))
            kinematic = jax.jit(lambda refs, c=controller: jax.lax.scan(lambda r, _: (jax.vmap(c.step)(r), None), refs, None, length=steps)[0])
            batched = Batched(AutoReset(env) if share is None else AutoReset(env, reset_share=share))
            env_states = batched.reset(jax.random.key(0), n)
            actions = jnp.zeros((steps, n, env.action_size), jnp.float32)
            full = jax.jit(lambda states, actions, b=batched: jax.lax.scan(lambda s, a: (b.step(s, a), None), states, actions)[0].obs)
            t0 = time.perf_counter()
            jax.block_until_ready(kinematic(refs))
            jax.block_until_ready(full(env_states, actions))
            timed_rows.append({"kind": kind, "variant": variant, "runs": ((kinematic, (refs,)), (full, (env_states, actions))), "compile": time.perf_counter() - t0})
    # Every variant once per round, rounds repeated: this machine's speed drifts by more than the
    # differences measured, so each ratio is taken within a round (then the median over rounds).
    times = {(r["kind"], r["variant"]): [] for r in timed_rows}
    for _ in range(args.rounds):
        for r in timed_rows:
            spent = []
            for fn, fn_args in r["runs"]:
                t0 = time.perf_counter()
                jax.block_until_ready(fn(*fn_args))
                spent.append(time.perf_counter() - t0)
            times[r["kind"], r["variant"]].append(spent)
    print(f"{args.rounds} rounds, each variant once per round; rates are medians over rounds, env / playback the median of each round's ratio")
    print(f"{'controller':>16s} {'variant':>10s} {'controller steps/s':>19s} {'env-steps/s':>12s} {'env / playback':>15s} {'compile s':>10s}")
    for r in timed_rows:
        t = np.asarray(times[r["kind"], r["variant"]])
        base = np.asarray(times["playback", "every row" if r["variant"] == "every row" else "gathered"])
        ratio = statistics.median(base[:, 1] / t[:, 1])
        rate = lambda col: n * steps / statistics.median(t[:, col])
        print(f"{r['kind']:>16s} {r['variant']:>10s} {rate(0):19,.0f} {rate(1):12,.0f} {ratio:15.2f} {r['compile']:10.1f}", flush=True)

if __name__ == "__main__":
    main()
