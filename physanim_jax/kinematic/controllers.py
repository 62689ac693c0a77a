"""The kinematic controllers by name (`EnvConfig.kinematic`), each described once: how it is
built, which inputs an engine (or a joystick script) must supply, and what its desired velocity
and flags mean. The env builds from this table; the sidecar and the docs read it.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Mapping, Sequence

from physanim_jax.assets import ASSETS
from physanim_jax.kinematic.clips import ClipLibrary, KinematicController, make_clip_playback
from physanim_jax.kinematic.config import MatchingConfig

DEFAULT_STATE_MACHINE = ASSETS / "state_machines" / "deepmimic_locomotion.yaml"
"""The state machine used when `EnvConfig.state_machine` is empty (the DeepMimic locomotion set)."""


@dataclasses.dataclass(frozen=True)
class ControllerKind:
    """One controller: `make(library, ragdoll, clip_names, state_machine, matching)` builds it;
    `inputs(state_machine)` lists its inputs as {"name", "meaning"} (cheap: nothing is built);
    `desired_velocity` and `flags` say what the observation's two controller terms hold;
    `leashed`: its controller has a `translate`, so the env keeps it within
    `EnvConfig.reference_leash` of the simulated root.
    `state_machine` is the machine's YAML data (`read_state_machine`), None for the others;
    `matching` the `MatchingConfig` (read by motion matching only)."""

    name: str
    summary: str
    make: Callable[..., KinematicController]
    inputs: Callable[[Mapping | None], list[dict]]
    desired_velocity: str
    flags: str
    leashed: bool


def state_machine_path(path: str | os.PathLike) -> str:
    """The YAML a state machine controller reads: `path`, or the bundled default when empty."""
    return os.fspath(path) if os.fspath(path) else os.fspath(DEFAULT_STATE_MACHINE)


def read_state_machine(path: str | os.PathLike) -> dict:
    """The state machine YAML file at `path` (the bundled default when empty) as data, checked
    (`StateMachineError`, one line naming the file). Runs store this data, not the path, so
    play, evaluate and export do not depend on the file staying where it was."""
    from physanim_jax.kinematic.state_machine import StateMachineError, parse_state_machine_config, read_state_machine_yaml

    source = state_machine_path(path)
    data = read_state_machine_yaml(source)
    parse_state_machine_config(data, source)
    try:  # checkpoints and sidecars store it as JSON
        return json.loads(json.dumps(data))
    except (TypeError, ValueError) as e:
        raise StateMachineError(source, f"holds a value JSON cannot store ({e})") from None


def state_machine_of(config) -> dict | None:
    """The state machine data an `EnvConfig` trains on: its file read when `kinematic` is
    "state_machine", else None."""
    return read_state_machine(config.state_machine) if config.kinematic == "state_machine" else None


def _make_playback(library: ClipLibrary, ragdoll, clip_names: Sequence[str], machine: Mapping | None, matching: MatchingConfig) -> KinematicController:
    return make_clip_playback(library)


def _make_state_machine(
    library: ClipLibrary, ragdoll, clip_names: Sequence[str], machine: Mapping | None, matching: MatchingConfig
) -> KinematicController:
    from physanim_jax.kinematic.state_machine import compile_state_machine, make_state_machine, parse_state_machine_config

    config = parse_state_machine_config(machine, "state machine")
    compiled = compile_state_machine(config, clip_names, [bool(c) for c in library.cyclic], library.dt)
    return make_state_machine(library, compiled)


def _make_motion_matching(
    library: ClipLibrary, ragdoll, clip_names: Sequence[str], machine: Mapping | None, matching: MatchingConfig
) -> KinematicController:
    from physanim_jax.kinematic.motion_matching import make_motion_matching

    return make_motion_matching(library, ragdoll, matching)


def _state_machine_inputs(machine: Mapping | None) -> list[dict]:
    from physanim_jax.kinematic.state_machine import parse_state_machine_config

    config = parse_state_machine_config(machine, "state machine")
    role = {config.speed_input: "the desired speed (m/s)", config.direction_input: "the desired direction (rad, relative to the reference's heading)"}
    out = []
    for x in config.inputs:
        kind = "a button, 0 or 1" if x.kind == "flag" else f"a value, trained on [{x.low:g}, {x.high:g}]"
        meaning = f"{role[x.name]}; " if x.name in role else ""
        out.append({"name": x.name, "meaning": meaning + kind + (" (observed as a flag)" if x.name in config.flags else "")})
    return out


def _matching_inputs(machine: Mapping | None) -> list[dict]:
    from physanim_jax.kinematic.motion_matching import INPUTS

    low, high = MatchingConfig().speed_range
    meaning = {
        "direction": "the desired direction of travel (rad, world yaw, counter-clockwise from +x)",
        "speed": f"the desired speed (m/s), trained on the speeds within [{low:g}, {high:g}] the clips reach (their speeds x env.matching.rate_range)",
    }
    return [{"name": n, "meaning": meaning[n]} for n in INPUTS]


CONTROLLERS = {
    k.name: k
    for k in (
        ControllerKind(
            name="playback",
            summary="the clips as they are, a random clip and frame per episode",
            make=_make_playback,
            inputs=lambda machine: [],
            desired_velocity="the reference root's world (x, y) velocity: reference qvel[0:2] with the playback offset's rotation applied",
            flags="[0, 0]",
            leashed=False,
        ),
        ControllerKind(
            name="state_machine",
            summary="a hierarchical state machine (`EnvConfig.state_machine`, YAML) under a random command",
            make=_make_state_machine,
            inputs=_state_machine_inputs,
            desired_velocity="speed * (cos(h + d), sin(h + d)): the speed and direction inputs, h the reference root's heading",
            flags="the machine's two flag inputs (0 where unassigned)",
            leashed=True,
        ),
        ControllerKind(
            name="motion_matching",
            summary="motion matching over a feature database of the clips, on a random joystick",
            make=_make_motion_matching,
            inputs=_matching_inputs,
            desired_velocity="speed * (cos(direction), sin(direction)): the joystick's goal velocity, world",
            flags="[0, 0]",
            leashed=True,
        ),
    )
}
"""Every controller `EnvConfig.kinematic` may name."""


def make_controller(
    name: str,
    library: ClipLibrary,
    ragdoll,
    clip_names: Sequence[str],
    state_machine: Mapping | None = None,
    matching: MatchingConfig = MatchingConfig(),
) -> KinematicController:
    """The controller called `name` over `library` (see `CONTROLLERS`); `state_machine`: the
    machine's data (`read_state_machine`) for "state_machine"; `matching`: motion matching's settings."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown kinematic controller {name!r}; available: {list(CONTROLLERS)}")
    return CONTROLLERS[name].make(library, ragdoll, clip_names, state_machine, matching)
