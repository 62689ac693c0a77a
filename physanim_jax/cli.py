"""The `physanim` command line."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from physanim_jax.api import POLICIES
from physanim_jax.checks import COUNT_OR_ZERO, MAX_PIXELS, MAX_STARTS, POSITIVE, SECONDS, Range, did_you_mean


def _ragdoll_config(
    rig: str | None, motions: list[str], scale: float | None, overrides: list[str], sections: tuple[str, ...] = ("rig", "ragdoll")
):
    """The `TrainConfig` that `physanim ragdoll RIG --motion CLIP --scale S KEY=VALUE...` names:
    the flags fill the `rig` section, then each `SECTION.KEY=VALUE` of `sections` applies on
    top, typed as `physanim train` types it (the same schema, then `from_dict`). Raises `ValueError`."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from physanim_jax.app import schema
    from physanim_jax.train.config import TrainConfig, check_key, from_dict

    for item in overrides:
        section, dot, _ = item.partition("=")[0].partition(".")
        if section not in sections or not dot:
            raise ValueError(f"expected {' or '.join(f'{s}.KEY=VALUE' for s in sections)}, got {item!r}")
        check_key(item.partition("=")[0])
    flags = {"path": rig, "motions": motions or None, "scale": scale}
    base = {"rig": {k: v for k, v in flags.items() if v is not None}}
    try:
        node = OmegaConf.merge(schema(), base, OmegaConf.from_dotlist(overrides))
    except OmegaConfBaseException as e:  # a misspelt key or a value of the wrong type
        raise ValueError(f"{e.full_key}: {str(e).splitlines()[0]}") from None
    return from_dict(TrainConfig, OmegaConf.to_container(node, resolve=True))


def _ragdoll(args: argparse.Namespace) -> int:
    from physanim_jax.env.report import format_report
    from physanim_jax.io import atomic_write_text, refuse_existing
    from physanim_jax.ragdoll import build_ragdoll
    from physanim_jax.train.loop import load_source_symmetry

    files = [a for a in args.items if "=" not in a]
    if len(files) > 1:
        raise ValueError(f"one rig file, got {files}")
    refuse_existing([args.out] if args.out else [], args.force)
    config = _ragdoll_config(files[0] if files else None, args.motion, args.scale, [a for a in args.items if "=" in a])
    rig, motions, symmetry = load_source_symmetry(config)
    if symmetry is None:
        symmetry = "none found, clips not mirrored" if config.rig.mirror else "not looked for (rig.mirror=false)"
    ragdoll = build_ragdoll(rig, motions, config.ragdoll)
    print(format_report(ragdoll, motions, config.env.observation, config.env.observed_bodies, symmetry))
    if args.out:
        atomic_write_text(args.out, ragdoll.xml)
        print(f"\nWrote {args.out}")
    return 0


def _reference(args: argparse.Namespace) -> int:
    import json

    from physanim_jax.io import atomic_write_text, refuse_existing, strict_json
    from physanim_jax.play.preview import check_preview, preview, write_preview
    from physanim_jax.train.loop import load_source, make_env

    files = [a for a in args.items if "=" not in a]
    if len(files) > 1:
        raise ValueError(f"one rig file, got {files}")
    overrides = [a for a in args.items if "=" in a]
    config = _ragdoll_config(files[0] if files else None, args.motion, args.scale, overrides, ("rig", "ragdoll", "env"))
    if args.out:
        check_preview(args.out)
    refuse_existing([p for p in (args.out, args.report) if p], args.force)
    env = make_env(config, *load_source(config))
    result = preview(env, joystick=args.joystick, duration=args.duration, episodes=args.episodes, seed=args.seed)
    print(json.dumps(result.report, indent=1))
    if args.report:
        atomic_write_text(args.report, strict_json(result.report, indent=1) + "\n")
        print(f"Wrote {args.report}")
    for path in write_preview(result, args.out) if args.out else []:
        print(f"Wrote {path}")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from physanim_jax.io import refuse_existing
    from physanim_jax.train.plot import plot_run

    refuse_existing([args.out] if args.out else [], args.force)  # the default is the run folder's own figure
    print(f"Wrote {plot_run(args.run, args.out)}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from physanim_jax.export.policy import export_policy
    from physanim_jax.io import refuse_existing

    refuse_existing([args.out, Path(args.out).with_suffix(".json"), *([args.vectors] if args.vectors else [])], args.force)
    model, sidecar = export_policy(args.checkpoint, args.out, flavour=args.flavour, step=args.step, vectors=args.vectors, vector_steps=args.vector_steps)
    print(f"Wrote {model} and {sidecar}" + (f", test vectors {args.vectors}" if args.vectors else ""))
    return 0


def _played(args: argparse.Namespace):
    """`play`'s result for the checkpoint, clip and span the command line names."""
    from physanim_jax import api

    _status(f"simulating clip {args.clip}")
    return api.play(args.checkpoint, clip=args.clip, frame=args.frame, duration=args.duration, motions=args.motion or (), joystick=args.joystick, step=args.step)


def _status(text: str) -> None:
    """What a long command is doing, on stderr when it is a terminal (a log stays clean)."""
    if sys.stderr.isatty():
        print(f"{text}...", file=sys.stderr, flush=True)


def _play(args: argparse.Namespace) -> int:
    from physanim_jax.io import refuse_existing
    from physanim_jax.play.write import check_output, result_paths, write_result

    check_output(args.out)
    refuse_existing(result_paths(args.out), args.force)
    result = _played(args)
    written = write_result(result, args.out)
    frames = result.simulated.num_frames
    fell = (
        "never fell"
        if result.failed_at is None
        else f"fell at frame {result.failed_at} ({result.failed_at / result.simulated.fps:.2f} s)"
    )
    # After a fall the distance says nothing about tracking: the figure is over the frames before it.
    upright = result.tracking_error[: max(result.failed_at or frames, 1)]
    span = "" if result.failed_at is None else f" over the {len(upright)} frames before the fall"
    print(f"{frames} frames at {result.simulated.fps:g} fps; position error {100 * upright.mean():.1f} cm (the rig's joints){span}; {fell}")
    for p in written:
        print(f"Wrote {p}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from physanim_jax.io import refuse_existing
    from physanim_jax.play.render import check_video, render_frames, write_video

    check_video(args.out)
    refuse_existing([args.out], args.force)
    result = _played(args)
    frames = render_frames(result, args.width, args.height, overlay=args.overlay, progress=True, mesh=args.mesh, ragdolls=args.ragdolls)
    print(f"Wrote {write_video(frames, result.simulated.fps, args.out)}")
    return 0


def _view(args: argparse.Namespace) -> int:
    from physanim_jax.io import refuse_existing
    from physanim_jax.play.view import check_html, write_view

    check_html(args.out)
    refuse_existing([args.out], args.force)
    result = _played(args)
    title = f"{result.rig.name}: {result.simulated.name.removesuffix('_simulated')}"
    print(f"Wrote {write_view(result, args.out, title, mesh=args.mesh)}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from physanim_jax import api
    from physanim_jax.io import atomic_write_text, refuse_existing, strict_json
    from physanim_jax.train.evaluate import format_failures, format_table, parse_pushes
    from physanim_jax.train.metrics import EngineLog

    refuse_existing([args.out], args.force)
    pushes = parse_pushes(args.push)
    _status(f"simulating {args.starts} start(s) per clip, {args.horizon:g} s each" + (f", unpushed and pushed at {len(pushes)} force(s)" if pushes else ""))
    # A diverged episode counts as a fall; MuJoCo's warning about it goes beside the figures.
    with EngineLog(Path(args.out).resolve().parent) as engine:
        result = api.evaluate(
            args.checkpoint, starts=args.starts, horizon=args.horizon, push=pushes, motions=args.motion or (),
            joystick=args.joystick, policy=args.policy, step=args.step, seed=args.seed,
        )
    print(format_table(result["clips"]))
    if failures := format_failures(result["clips"]):
        print(failures)
    if engine.count:
        print(f"{engine.count} MuJoCo warning(s) in {engine.path}")
    atomic_write_text(args.out, strict_json(result, indent=1) + "\n")  # an undefined figure is null
    print(f"Wrote {args.out}")
    return 0


def _playback_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="run folder, its checkpoints/ folder, or one checkpoint step folder")
    p.add_argument(
        "--motion",
        action="append",
        default=[],
        metavar="CLIP",
        help="play this clip of the same rig (default: the checkpoint's clips)",
    )
    p.add_argument("--clip", type=int, default=0, help="which clip (index, default 0)")
    p.add_argument("--frame", type=int, default=0, help="start at this control frame of the clip (default 0)")
    p.add_argument("--duration", type=float, help="seconds to simulate (default: to the joystick script's or the clip's end; a cyclic clip: 10 s)")
    _joystick_arg(p)
    p.add_argument("--step", type=int, help="checkpoint step (default: the latest)")


def _joystick_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--joystick",
        metavar="FILE",
        help="the kinematic controller's input over time: JSON rows {\"time\": s, <input>: value} or CSV time,<input>,..."
        " (default: its random input)",
    )


FLAG_RANGES = {
    "duration": SECONDS,
    "horizon": SECONDS,
    "starts": Range(1, MAX_STARTS, integer=True),
    "episodes": Range(1, MAX_STARTS, integer=True),
    "width": Range(16, MAX_PIXELS, integer=True, unit="pixels"),
    "height": Range(16, MAX_PIXELS, integer=True, unit="pixels"),
    "clip": COUNT_OR_ZERO,
    "frame": COUNT_OR_ZERO,
    "scale": POSITIVE,
}
"""The numbers each numeric flag takes (by its dest), checked before a command starts any work."""


def check_flags(args: argparse.Namespace) -> None:
    """Raise ValueError ("--horizon must be in (0, 3600] seconds, got inf") for a flag of `args`
    outside its `FLAG_RANGES` entry; flags left unset (None) are skipped."""
    for dest, allowed in FLAG_RANGES.items():
        value = getattr(args, dest, None)
        if value is not None:
            allowed.check(f"--{dest}", value)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block), and a did-you-mean for a misspelt option."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def _get_option_tuples(self, option_string):
        # An abbreviation of one option's two spellings (`--flav`: --flavour, --flavor) is that
        # option, not ambiguous (Python 3.11's argparse counts each spelling as a match).
        matches = {}
        for match in super()._get_option_tuples(option_string):
            matches.setdefault(id(match[0]), match)
        return list(matches.values())

    def refuse_unknown(self, extra: list[str]):
        """Exit with one line naming the unknown arguments, and the option closest to the first unknown one."""
        flags = [e.partition("=")[0] for e in extra if e.startswith("-")]
        options = [o for action in self._actions for o in action.option_strings]
        hint = did_you_mean(flags[0], options) if flags else ""
        self.exit(2, f"{self.prog}: error: unrecognized arguments: {' '.join(extra)}{hint or f' (see {self.prog} --help)'}\n")


def _mesh_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--no-mesh", dest="mesh", action="store_false", help="draw the ragdolls' capsules, not the character's own skinned mesh (glTF, USD)"
    )


def _force_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true", help="replace output files that already exist (without it they are refused)")


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="physanim", description="Physics-based character controllers from a rigged, animated character.")
    sub = parser.add_subparsers(dest="command", required=True)
    rd = sub.add_parser("ragdoll", help="generate a MuJoCo ragdoll from a rig and its clips, print its report, write its MJCF")
    rd.add_argument(
        "items",
        nargs="*",
        metavar="RIG|KEY=VALUE",
        help="RIG: a BVH, USD (.usd/.usda/.usdc/.usdz), FBX, glTF (.glb/.gltf) or DeepMimic character file (none: the bundled CMU walk); "
        "KEY=VALUE: a field of the ragdoll or rig section, as `physanim train` takes it (e.g. ragdoll.density=900; "
        "every field and its default: physanim_jax.ragdoll.RagdollConfig, physanim_jax.train.RigSource)",
    )
    rd.add_argument(
        "--motion",
        action="append",
        default=[],
        metavar="CLIP",
        help="extra clip of the same rig (repeatable; required for DeepMimic)",
    )
    rd.add_argument("--out", metavar="XML", help="write the MJCF here")
    rd.add_argument("--scale", type=float, help="metres per file unit (rig.scale)")
    _force_arg(rd)
    rd.set_defaults(func=_ragdoll)
    rf = sub.add_parser(
        "reference",
        help="the kinematic controller alone (no physics, no training): how well it follows its joystick, and its motion on the rig",
    )
    rf.add_argument(
        "items",
        nargs="*",
        metavar="RIG|KEY=VALUE",
        help="RIG as for `physanim ragdoll`; KEY=VALUE: a field of the rig, ragdoll or env section, as `physanim train` takes it "
        "(e.g. env.kinematic=motion_matching rig.mirror=false env.matching.rate_range=[1,1])",
    )
    rf.add_argument("--motion", action="append", default=[], metavar="CLIP", help="extra clip of the same rig (repeatable; required for DeepMimic)")
    rf.add_argument("--scale", type=float, help="metres per file unit (rig.scale)")
    _joystick_arg(rf)
    rf.add_argument("--duration", type=float, help="seconds (default: the joystick script's length, else 30)")
    rf.add_argument(
        "--episodes", type=int, help="episodes the figures pool, from random starts after the first (default: 1 with --joystick, else 16)"
    )
    rf.add_argument("--seed", type=int, default=0, help="seeds the starts and the controller's random input")
    rf.add_argument(
        "--out",
        metavar="FILE",
        help="write the first episode's motion: preview.html (the viewer of `physanim view`), .bvh, .usda|.usdc|.usd or .glb|.gltf",
    )
    rf.add_argument("--report", metavar="JSON", help="also write the figures here")
    _force_arg(rf)
    rf.set_defaults(func=_reference)
    sub.add_parser(
        "train",
        help="train a controller (Hydra: `physanim train [group=option] [key=value] [-m]`; no arguments: the bundled character)",
        add_help=False,
    )
    ex = sub.add_parser(
        "export", help="export a checkpoint's policy to ONNX (Unity ML-Agents / Sentis, Unreal NNE) with a JSON sidecar"
    )
    ex.add_argument("checkpoint", help="run folder, its checkpoints/ folder, or one checkpoint step folder")
    ex.add_argument(
        "--out", default="policy.onnx", metavar="ONNX", help="model path (sidecar: same name, .json); default policy.onnx"
    )
    ex.add_argument(
        "--flavour",
        "--flavor",
        choices=("mlagents", "plain"),
        default="mlagents",
        help="mlagents: ML-Agents' inputs/outputs; plain: one input, one output",
    )
    ex.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
    ex.add_argument(
        "--vectors", metavar="JSON", help="also write test vectors here: the first control steps as the trainer computes them, for a port to check itself"
    )
    ex.add_argument("--vector-steps", type=int, default=60, help="control steps in the test vectors (default 60: 2 s at 30 Hz)")
    _force_arg(ex)
    ex.set_defaults(func=_export)
    pa = sub.add_parser("play", help="run a trained policy and write the simulated animation on the original rig (USD, BVH or glTF)")
    _playback_args(pa)
    pa.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="result.usda|.usdc|.usd (both tracks in one stage), result.glb|.gltf (a glTF character's own file plus both "
        "tracks as animations) or result.bvh",
    )
    _force_arg(pa)
    pa.set_defaults(func=_play)
    rn = sub.add_parser(
        "render",
        help="a GIF or MP4 of the reference and the simulation, labelled: the character's own skinned mesh where its file has one, "
        "else the ragdolls (needs offscreen OpenGL: MUJOCO_GL=egl or osmesa)",
    )
    _playback_args(rn)
    rn.add_argument("--out", required=True, metavar="VIDEO", help="result.gif or result.mp4 (by the suffix)")
    rn.add_argument("--overlay", action="store_true", help="both in one panel, the reference as translucent blue capsules (default: side by side)")
    _mesh_arg(rn)
    rn.add_argument("--ragdolls", action="store_true", help="draw the ragdolls' capsules through the mesh too (translucent)")
    rn.add_argument("--width", type=int, default=320, help="width of each panel in pixels")
    rn.add_argument("--height", type=int, default=320, help="height in pixels")
    _force_arg(rn)
    rn.set_defaults(func=_render)
    vw = sub.add_parser("view", help="one self-contained HTML file that plays the reference and the simulation in a browser, with a timeline")
    _playback_args(vw)
    vw.add_argument("--out", default="result.html", metavar="HTML", help="default result.html")
    _mesh_arg(vw)
    _force_arg(vw)
    vw.set_defaults(func=_view)
    ev = sub.add_parser(
        "evaluate", help="how well a trained policy tracks its clips: survival and tracking errors from evenly spaced starts"
    )
    ev.add_argument("checkpoint", help="run folder, its checkpoints/ folder, or one checkpoint step folder")
    ev.add_argument("--motion", action="append", default=[], metavar="CLIP", help="evaluate on this clip of the same rig (repeatable; default: the checkpoint's clips)")
    ev.add_argument("--starts", type=int, default=16, help="start frames per clip, evenly spaced from its first (default 16)")
    ev.add_argument("--horizon", type=float, default=10.0, metavar="SECONDS", help="episode length; a clip ending sooner is a success (default 10)")
    ev.add_argument(
        "--push",
        default="0",
        metavar="NEWTONS[,NEWTONS...]",
        help="also play each start with horizontal torso pushes of each of these forces (e.g. 100 or 50,100,200,300), 0.2 s every 2 s;"
        " reports survival and recovery time per force",
    )
    ev.add_argument("--policy", choices=POLICIES, default="trained", help="the checkpoint's deterministic policy, or zero actions (the baseline)")
    ev.add_argument("--seed", type=int, default=0, help="seeds the push directions and the controller's random input")
    _joystick_arg(ev)
    ev.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
    ev.add_argument("--out", default="evaluation.json", metavar="JSON", help="write the figures here (default evaluation.json)")
    _force_arg(ev)
    ev.set_defaults(func=_evaluate)
    pl = sub.add_parser("plot", help="write a PNG of a run's training curves")
    pl.add_argument("run", help="run folder (holds metrics.jsonl)")
    pl.add_argument("--out", metavar="PNG", help="default: RUN/training_curves.png")
    _force_arg(pl)
    pl.set_defaults(func=_plot)
    for command in sub.choices.values():
        command.set_defaults(parser=command)  # `main` reports unknown arguments with the command's own options
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:
        # Hydra parses its own command line (overrides, -m, --help, --cfg job).
        from physanim_jax.app import main as train_main

        return train_main(argv[1:])
    parser = make_parser()
    # argparse stops filling a positional list at the first option: `ragdoll`'s KEY=VALUE items
    # after `--out XML` come back unrecognised and are its items still.
    args, extra = parser.parse_known_args(argv)
    if extra and (args.command not in ("ragdoll", "reference") or any(e.startswith("-") for e in extra)):
        args.parser.refuse_unknown(extra)
    if extra:
        args.items += extra
    # orbax's read-only checkpoint notices (absl WARNINGs) are not the user's business.
    logging.getLogger("absl").setLevel(logging.ERROR)
    try:
        check_flags(args)
        return args.func(args)
    except Exception as e:
        # Imported here, not above: `physanim --help` and a refused flag never start JAX.
        from physanim_jax.checkpoints import quiet_teardown

        # Bad input is a `PhysanimError` (a ValueError) or the OS's refusal; JAX's and MuJoCo's
        # own refusals are RuntimeErrors. Anything else is a bug: its traceback is shown.
        if not isinstance(e, (OSError, ValueError, RuntimeError)):
            raise
        quiet_teardown()
        print(f"physanim {args.command}: error: {e}", file=sys.stderr)
        return 2


def run() -> None:
    """The `physanim` console command: `main`, then exit. After an error line (status 2) the
    process ends at once: orbax may still have reads in flight from a damaged checkpoint, and
    letting the interpreter tear them down prints their tracebacks at random under that line."""
    import os

    try:
        code = main()
    except SystemExit as e:  # `physanim train` errors leave Hydra this way
        code = e.code if isinstance(e.code, int) else 1
    if code == 2:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(2)
    sys.exit(code)


if __name__ == "__main__":
    run()
