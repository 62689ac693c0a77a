"""How well the motion-matching reference follows the joystick, with and without mirrored clips
and warping, measured side by side in one run (the kinematic controller alone: no physics, no
policy).

  python benchmarks/steering.py [--rig RIG --motion CLIP ...] [--envs 64] [--seconds 30]
                                [--variants NAME,...] [--out steering.json] [KEY=VALUE ...]

Per variant: the scripted courses of `kinematic.steering.COURSES` (straight at 0.8, 1.7, 2.6
and 3.5 m/s, a 90 and a 180 degree turn, a slalom), each from the first clip's first frame, and
the random joystick training uses (`--envs` random starts, `--seconds` each). Figures as
`physanim reference` reports them (`kinematic.steering`): velocity and heading errors leave out
the second after each command change; foot sliding beside the clips' own, weighted by play.
KEY=VALUE: config overrides applied to every variant (as `physanim train` takes them).

Default character: the DeepMimic humanoid and its locomotion set, bundled with the package.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import yaml

import physanim_jax  # noqa: F401  (sets the XLA:CPU workaround flag before JAX starts)
from physanim_jax.assets import DEEPMIMIC_HUMANOID, LOCOMOTION_CLIPS, deepmimic_motion
from physanim_jax.kinematic import steering
from physanim_jax.train.config import TrainConfig, from_dict, to_dict
from physanim_jax.train.loop import load_source, make_env

BEFORE = {
    "env.matching.rate_range": [1.0, 1.0],
    "env.matching.turn_warp_rate": 0.0,
    "env.matching.reachable_commands": False,
    "env.matching.plant_feet": False,
    "env.matching.trajectory_position_weight": 1.0,
}
"""Motion matching as it was before warping: clips at their own rate and heading, feet free,
commands anywhere in the speed range, Holden's trajectory weight."""
VARIANTS = {
    "as before": {"rig.mirror": False, **BEFORE},
    "mirrored": {"rig.mirror": True, **BEFORE},
    "warped": {"rig.mirror": False},
    "mirrored + warped": {"rig.mirror": True},
}
"""Each variant's overrides on top of the defaults (motion matching; the last is the default config)."""


def configured(rig: str, motions: list[str], overrides: dict) -> TrainConfig:
    data = to_dict(TrainConfig())
    data["rig"] |= {"path": rig, "motions": motions}
    data["env"] |= {"kinematic": "motion_matching"}
    for key, value in overrides.items():
        *sections, name = key.split(".")
        node = data
        for s in sections:
            node = node[s]
        node[name] = value
    return from_dict(TrainConfig, data)


def measure(config: TrainConfig, envs: int, seconds: float, seed: int) -> dict:
    """{"courses": {name: figures}, "courses_mean": {...}, "random": figures} for one config."""
    env = make_env(config, *load_source(config))
    dt, controller = env.control_dt, env.controller
    scripts = {name: steering.course_script(name, controller.inputs) for name in steering.COURSES}
    steps = max(int(round(s.duration / dt)) for s in scripts.values())
    inputs = jnp.asarray(np.stack([s.inputs(steps, dt) for s in scripts.values()], 1))
    run = steering.make_reference_rollout(controller, steps)
    frames = run(steering.first_frame(len(scripts)), jax.random.split(jax.random.key(seed), len(scripts)), inputs)
    courses = {}
    for e, (name, script) in enumerate(scripts.items()):
        length = int(round(script.duration / dt)) + 1
        one = steering.ReferenceFrames(*(a[:length, e : e + 1] for a in frames))
        courses[name] = steering.reference_figures(one, env.ragdoll, env.library, env.clip_names)
    mean = {
        k: round(float(np.mean([c[k]["mean"] for c in courses.values() if c[k]["mean"] is not None])), 4)
        for k in ("velocity_error_m_s", "heading_error_deg")
    }
    slide = [c["foot_sliding_cm_s"] for c in courses.values() if c["foot_sliding_cm_s"]["reference"] is not None]
    mean["foot_sliding_ratio"] = round(float(np.mean([s["reference"] / s["clips"] for s in slide])), 3) if slide else None

    key_starts, key_run = jax.random.split(jax.random.key(seed + 1))
    steps = int(round(seconds / dt))
    random_run = steering.make_reference_rollout(controller, steps)
    frames = random_run(steering.random_starts(env.library, key_starts, envs), jax.random.split(key_run, envs), None)
    random = steering.reference_figures(frames, env.ragdoll, env.library, env.clip_names)
    return {"clips": len(env.clip_names), "courses": courses, "courses_mean": mean, "random": random}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", default=str(DEEPMIMIC_HUMANOID))
    parser.add_argument("--motion", action="append", default=[])
    parser.add_argument("--envs", type=int, default=64, help="random-joystick episodes")
    parser.add_argument("--seconds", type=float, default=30.0, help="length of each random-joystick episode")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names of VARIANTS")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="also write every figure to this JSON file")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    args = parser.parse_args()
    # The bundled locomotion set goes with the bundled humanoid; another rig brings its own clips.
    motions = args.motion or ([str(deepmimic_motion(c)) for c in LOCOMOTION_CLIPS] if args.rig == str(DEEPMIMIC_HUMANOID) else [])
    extra = {k: yaml.safe_load(v) for k, _, v in (item.partition("=") for item in args.overrides)}
    print(f"device: {jax.devices()[0].device_kind}; rig {args.rig}; {len(motions)} clips; random joystick {args.envs} x {args.seconds:g} s")
    results = {}
    for name in args.variants.split(","):
        started = time.perf_counter()
        results[name] = measure(configured(args.rig, motions, VARIANTS[name] | extra), args.envs, args.seconds, args.seed)
        results[name]["seconds_to_measure"] = round(time.perf_counter() - started, 1)

    course_names = list(steering.COURSES)
    print("\nvelocity error (m/s, mean) / heading error (deg, mean) / foot sliding (cm/s, reference vs clips) per course")
    print(f"{'variant':20s}" + "".join(f"{c:>17s}" for c in course_names) + f"{'courses':>17s}{'random':>17s}")
    for name, r in results.items():
        cells = [f"{c['velocity_error_m_s']['mean']:.2f}/{c['heading_error_deg']['mean']:.0f}" for c in r["courses"].values()]
        mean, rnd = r["courses_mean"], r["random"]
        cells.append(f"{mean['velocity_error_m_s']:.2f}/{mean['heading_error_deg']:.0f}")
        cells.append(f"{rnd['velocity_error_m_s']['mean']:.2f}/{rnd['heading_error_deg']['mean']:.0f}")
        print(f"{name:20s}" + "".join(f"{c:>17s}" for c in cells))
    print("\nfoot sliding (cm/s) reference / clips, ratio; transitions per second; clips in the database")
    for name, r in results.items():
        rnd = r["random"]["foot_sliding_cm_s"]
        ratio = r["courses_mean"]["foot_sliding_ratio"]
        print(
            f"{name:20s} courses ratio {ratio}; random {rnd['reference']} / {rnd['clips']} ({rnd['reference'] / rnd['clips']:.2f}x); "
            f"{r['random']['transitions_per_s']:.2f} transitions/s; {r['clips']} clips"
        )
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=1)
        print(f"\nWrote {args.out}")


if __name__ == "__main__":
    main()
