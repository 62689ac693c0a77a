"""A hierarchical animation state machine as a batched, jittable kinematic controller.

The shape of Unity's Animator Controller and Unreal's state machines: leaf states play clips
(looping or one-shot); transitions fire on conditions over a small input vector (thresholds on
speed or direction, button flags) and on the source's exit time, and cross-fade over a duration;
sub-machines nest, have an entry (a default state, optionally preceded by conditional entries)
and an exit. Described in YAML (e.g. `assets/state_machines/deepmimic_locomotion.yaml`).

Host side, once: `load_state_machine_config` reads the YAML into typed dataclasses,
`compile_state_machine` flattens the hierarchy into a `StateMachine` of arrays:
  leaves [S]: clip, loop; the transition table [R] in priority order: source mask [R, S]
  (a state, every leaf of a sub-machine, or every leaf for Any State), destination leaf
  (a sub-machine resolves to its entry; a conditional entry becomes extra rows), conditions
  [R, K] (input index, comparison, threshold), exit time, duration, destination offset.
Device side, pure JAX (vmap over envs): `state_machine_reset`, `state_machine_step`
(explicit inputs, scripted play), `state_machine_step_random` (a random command at random
intervals, keyed from the state: training), `state_machine_pose`, `desired_velocity`, `flags`;
`make_state_machine` wraps them as a `KinematicController`.

Semantics (fixed, not configurable): one transition at a time and no interruption (Unity's
"Interruption Source: None"): while a cross-fade runs no transition is evaluated; the source
keeps playing during the fade. Among the rows valid at a step the first in priority order fires:
rows sort by `priority` (smaller first, default 0), then Any State rows, then sub-machine rows
(outer before inner), then state rows, then listing order. The destination's root is aligned to
the source's root position and heading at the moment of the transition (an SE(2) offset, as
`clips.py` does across loops), so the root never jumps.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import yaml
from flax import struct

from physanim_jax.errors import PhysanimError
from physanim_jax.geometry import planar, quat
from physanim_jax.kinematic.clips import (
    NUM_FLAGS,
    ClipLibrary,
    KinematicController,
    PlaybackState,
    playback_pose,
    translate_playback,
)
from physanim_jax.rig.skeleton import short

"""Flags the observation holds (`env.observations`' "controller_flags" term)."""

OPS = (None, ">", ">=", "<", "<=")
"""Comparison codes of the condition table; code 0 (padding) always holds."""

SYNC = -1.0
"""`offset` code: start the destination at the source's normalised time within its loop."""


class StateMachineError(PhysanimError):
    """A state machine description that cannot be compiled; the message is one line naming the
    file and where in it (`states[2].clip`)."""


MAX_YAML_BYTES = 2**20
"""Size of a state machine YAML file (the bundled one is 2 KB): bounds what parsing it can cost."""


class _NoAliasLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases (`*name`): 2.8 KB of nested aliases ("billion
    laughs") make a value of billions of elements, which any check or message then walks. A
    state machine never needs one."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            problem = f"aliases (*{event.anchor[:40]}) are not read: write the value out"
            raise yaml.composer.ComposerError(None, None, problem, event.start_mark)
        return super().compose_node(parent, index)


# ----------------------------------------------------------------------------------------------
# Typed description (what the YAML holds)
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """One entry of the input vector (its index is its position in `inputs`)."""

    name: str
    kind: str = "value"
    """"value": a number drawn uniformly in [low, high] by the random generator; "flag": a
    button, 0 or 1, pressed with `probability` per random command."""
    low: float = 0.0
    high: float = 1.0
    probability: float = 0.0


@dataclasses.dataclass(frozen=True)
class Condition:
    """`input op threshold`, e.g. "speed > 1.8"; a flag alone is "flag > 0.5", "not flag" is "flag < 0.5"."""

    input: str
    op: str
    threshold: float


@dataclasses.dataclass(frozen=True)
class TransitionSpec:
    """A one-way transition inside one machine.

    source: a child state or sub-machine of that machine, or "any" (every leaf below it).
    destination: a child, a path into a child ("ground/run"), or "exit" (leaves the machine)."""

    source: str
    destination: str
    conditions: tuple[Condition, ...] = ()
    exit_time: float | None = None
    """Normalised time of the source state at or after which the transition may fire (< 1:
    within every loop; >= 1: after that many loops / the end of a one-shot clip); None: any time."""
    duration: float = 0.25
    """Cross-fade seconds (0: a cut, the root still aligned)."""
    offset: float = 0.0
    """Normalised time the destination starts at, or `SYNC` ("sync" in YAML)."""
    priority: int = 0
    """Smaller fires first; ties keep the rule in the module doc."""
    can_self: bool = False
    """Whether it may fire when the destination is the state already playing (Any State loops)."""


@dataclasses.dataclass(frozen=True)
class EntrySpec:
    """One entry of a machine: go to `destination` if `conditions` hold (the last has none)."""

    destination: str
    conditions: tuple[Condition, ...] = ()


@dataclasses.dataclass(frozen=True)
class StateSpec:
    """A leaf state: plays `clip`; `loop` None takes the clip's own cyclic flag."""

    name: str
    clip: str
    loop: bool | None = None


@dataclasses.dataclass(frozen=True)
class MachineSpec:
    """A (sub-)machine: its states, sub-machines, transitions among them, entry and exit.

    exit: where "exit" goes, a name in the parent machine (None: the parent's entry)."""

    name: str
    entry: tuple[EntrySpec, ...]
    states: tuple[StateSpec, ...] = ()
    machines: tuple[MachineSpec, ...] = ()
    transitions: tuple[TransitionSpec, ...] = ()
    exit: str | None = None


@dataclasses.dataclass(frozen=True)
class StateMachineConfig:
    """A whole state machine description (`load_state_machine_config` reads one from YAML)."""

    inputs: tuple[InputSpec, ...]
    root: MachineSpec
    speed_input: str | None = None
    """The input holding the desired speed (m/s) for `desired_velocity`."""
    direction_input: str | None = None
    """The input holding the desired direction (rad, relative to the reference's heading)."""
    flags: tuple[str, ...] = ()
    """Flag inputs the observation sees, at most `NUM_FLAGS` (padded with zeros)."""
    command_interval: tuple[float, float] = (1.0, 4.0)
    """Seconds between random commands, drawn uniformly."""
    start: str = "random"
    """Reset: "entry" (the root's entry, first frame) or "random" (a random leaf and frame)."""
    source: str = "<memory>"
    """Where it was read from (error messages name it)."""


# ----------------------------------------------------------------------------------------------
# YAML -> typed description
# ----------------------------------------------------------------------------------------------

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_CONDITION = re.compile(rf"^\s*(?:(not)\s+|(!))?\s*([A-Za-z_]\w*)\s*(?:(<=|>=|<|>)\s*({_NUMBER}))?\s*$")
"""'speed > 1.8', 'sprint', 'not sprint' / '!sprint'."""


def _fail(source: str, where: str, problem: str) -> StateMachineError:
    return StateMachineError(source, f"{where}: {problem}" if where else problem)


def _keys(source: str, where: str, d: Any, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise _fail(source, where, f"expected a mapping, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise _fail(source, where, f"unknown key {short(unknown[0], 60)} (allowed: {', '.join(sorted(allowed))})")
    missing = sorted(required - set(d))
    if missing:
        raise _fail(source, where, f"missing key {short(missing[0], 60)}")
    return d


def _condition(source: str, where: str, text: Any) -> Condition:
    m = _CONDITION.match(text) if isinstance(text, str) else None
    if m is None or (m.group(4) and (m.group(1) or m.group(2))):
        raise _fail(source, where, f"bad condition {short(text, 60)} (expected 'input > 1.5', 'flag' or 'not flag')")
    name, op, value = m.group(3), m.group(4), m.group(5)
    if op is None:
        return Condition(name, "<" if (m.group(1) or m.group(2)) else ">", 0.5)
    return Condition(name, op, float(value))


def _conditions(source: str, where: str, items: Any) -> tuple[Condition, ...]:
    if items is None:
        return ()
    if isinstance(items, str):
        items = [items]
    if not isinstance(items, list):
        raise _fail(source, where, f"conditions must be a list, got {short(items, 60)}")
    return tuple(_condition(source, where, c) for c in items)


def _number(source: str, where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(source, where, f"{key} must be a number, got {short(value, 60)}")
    return float(value)


def _mapping(source: str, where: str, d: Any) -> dict:
    if not isinstance(d, dict):
        raise _fail(source, where, f"expected a mapping of names, got {short(d, 60)}")
    return d


def _machine(source: str, path: str, d: Any) -> MachineSpec:
    d = _keys(source, f"machine {path}", d, {"entry", "states", "machines", "transitions", "exit"}, {"entry"})
    states = []
    for name, s in _mapping(source, f"machine {path} states", d.get("states") or {}).items():
        where = f"state {path}/{name}"
        s = {"clip": s} if isinstance(s, str) else s
        s = _keys(source, where, s, {"clip", "loop"}, {"clip"})
        if "loop" in s and not isinstance(s["loop"], bool):
            raise _fail(source, where, f"loop must be true or false, got {short(s['loop'], 60)}")
        states.append(StateSpec(str(name), str(s["clip"]), s.get("loop")))
    children = _mapping(source, f"machine {path} machines", d.get("machines") or {})
    machines = tuple(_machine(source, f"{path}/{name}", m) for name, m in children.items())
    entry = d["entry"]
    if isinstance(entry, str):
        entries = (EntrySpec(entry),)
    elif isinstance(entry, list) and entry:
        entries = []
        for i, e in enumerate(entry):
            e = _keys(source, f"machine {path} entry {i}", e, {"to", "conditions"}, {"to"})
            entries.append(EntrySpec(str(e["to"]), _conditions(source, f"machine {path} entry {i}", e.get("conditions"))))
        if entries[-1].conditions:
            raise _fail(source, f"machine {path} entry", "the last entry is the default and must have no conditions")
        entries = tuple(entries)
    else:
        raise _fail(source, f"machine {path}", f"entry must be a state name or a list of {{to, conditions}}, got {short(entry, 60)}")
    transitions = []
    if not isinstance(d.get("transitions") or [], list):
        raise _fail(source, f"machine {path} transitions", "must be a list")
    for i, t in enumerate(d.get("transitions") or []):
        where = f"machine {path} transition {i}"
        keys = {"from", "to", "conditions", "exit_time", "duration", "offset", "priority", "can_self"}
        t = _keys(source, where, t, keys, {"from", "to"})
        where = f"machine {path} transition {i} ({t['from']} -> {t['to']})"
        if "exit_time" not in t and not t.get("conditions"):
            raise _fail(source, where, "needs conditions or an exit_time (it would fire at once)")
        offset = t.get("offset", 0.0)
        offset = SYNC if offset == "sync" else _number(source, where, "offset", offset)
        exit_time = None if t.get("exit_time") is None else _number(source, where, "exit_time", t["exit_time"])
        duration = _number(source, where, "duration", t.get("duration", 0.25))
        if duration < 0 or (exit_time is not None and exit_time < 0) or not (offset == SYNC or 0.0 <= offset < 1.0):
            raise _fail(source, where, "duration and exit_time must be >= 0, offset in [0, 1) or 'sync'")
        if not isinstance(t.get("priority", 0), int) or not isinstance(t.get("can_self", False), bool):
            raise _fail(source, where, "priority must be an integer, can_self true or false")
        transitions.append(
            TransitionSpec(
                str(t["from"]), str(t["to"]), _conditions(source, where, t.get("conditions")), exit_time, duration, offset,
                t.get("priority", 0), t.get("can_self", False),
            )
        )
    exit_ = d.get("exit")
    return MachineSpec(path.rsplit("/", 1)[-1], entries, tuple(states), machines, tuple(transitions), None if exit_ is None else str(exit_))


def parse_state_machine_config(data: Any, source: str = "<memory>") -> StateMachineConfig:
    """A `StateMachineConfig` from YAML data (see the example config for the shape)."""
    d = _keys(source, "", data, {"inputs", "machine", "velocity", "flags", "command_interval", "start"}, {"inputs", "machine"})
    if not isinstance(d["inputs"], list) or not d["inputs"]:
        raise _fail(source, "inputs", "must be a non-empty list")
    inputs = []
    for i, x in enumerate(d["inputs"]):
        x = _keys(source, f"input {i}", x, {"name", "kind", "low", "high", "probability"}, {"name"})
        where = f"input {x['name']}"
        low, high, p = (_number(source, where, k, x.get(k, v)) for k, v in (("low", 0.0), ("high", 1.0), ("probability", 0.0)))
        spec = InputSpec(str(x["name"]), x.get("kind", "value"), low, high, p)
        if spec.kind not in ("value", "flag") or spec.low > spec.high or not 0.0 <= spec.probability <= 1.0:
            raise _fail(source, f"input {spec.name}", "kind must be value or flag, low <= high, probability in [0, 1]")
        inputs.append(spec)
    velocity = _keys(source, "velocity", d.get("velocity") or {}, {"speed", "direction"})
    interval = d.get("command_interval", [1.0, 4.0])
    if not (isinstance(interval, list) and len(interval) == 2) or not 0 < _number(
        source, "command_interval", "low", interval[0]
    ) <= _number(source, "command_interval", "high", interval[1]):
        raise _fail(source, "command_interval", f"must be [low, high] seconds with 0 < low <= high, got {short(interval, 60)}")
    start = d.get("start", "random")
    if start not in ("entry", "random"):
        raise _fail(source, "start", f"must be 'entry' or 'random', got {short(start, 60)}")
    flags = d.get("flags") or []
    if not isinstance(flags, list) or len(flags) > NUM_FLAGS:
        raise _fail(source, "flags", f"must be a list of at most {NUM_FLAGS} flag inputs, got {short(flags, 60)}")
    return StateMachineConfig(
        inputs=tuple(inputs),
        root=_machine(source, "root", d["machine"]),
        speed_input=velocity.get("speed"),
        direction_input=velocity.get("direction"),
        flags=tuple(str(f) for f in flags),
        command_interval=(float(interval[0]), float(interval[1])),
        start=start,
        source=source,
    )


def read_state_machine_yaml(path: str | os.PathLike) -> Any:
    """The data of a state machine YAML file, unchecked (a file that cannot be read or parsed:
    `StateMachineError`, one line naming it)."""
    source = os.fspath(path)
    try:
        with open(source, "rb") as f:
            data = f.read(MAX_YAML_BYTES + 1)
    except OSError as e:
        raise _fail(source, "", f"cannot read file: {e.strerror or e}") from None
    if len(data) > MAX_YAML_BYTES:
        raise _fail(source, "", f"file is over {MAX_YAML_BYTES // 2**10} KiB; a state machine is at most that")
    try:
        return yaml.load(data.decode("utf-8"), Loader=_NoAliasLoader)
    except UnicodeDecodeError as e:
        raise _fail(source, "", f"not UTF-8 text (byte {e.start:,})") from None
    except RecursionError:
        raise _fail(source, "", "nested too deeply") from None
    except yaml.YAMLError as e:
        raise _fail(source, "", str(e)) from None


def load_state_machine_config(path: str | os.PathLike) -> StateMachineConfig:
    """Read a state machine YAML file (errors: `StateMachineError`, one line naming the file)."""
    return parse_state_machine_config(read_state_machine_yaml(path), os.fspath(path))


# ----------------------------------------------------------------------------------------------
# Compiled tables
# ----------------------------------------------------------------------------------------------


class StateMachine(struct.PyTreeNode):
    """A compiled state machine: the flattened hierarchy as arrays (S leaves, R transition rows
    in priority order, K conditions per row, I inputs).

    Attributes:
      clip: [S] library clip of each leaf.   loop: [S] whether each leaf loops.
      entry: [] the root entry's default leaf.
      source: [R, S] whether row r applies while leaf s plays.
      destination: [R] leaf each row goes to.
      cond_input: [R, K] input index.   cond_op: [R, K] index into `OPS` (0: padding, true).
      cond_threshold: [R, K].
      exit_time: [R] normalised source time, < 0: none.   duration: [R] seconds.
      offset: [R] destination start (normalised, or `SYNC`).   can_self: [R].
      input_low, input_high, input_probability: [I] the random generator's ranges.
      input_flag: [I] whether each input is a button.
      speed_index, direction_index: [] input indices (-1: none).   flag_index: [NUM_FLAGS] (-1: zero).
      command_interval: [2] control steps between random commands (low, high).
      random_start: whether reset picks a random leaf and frame.
      leaf_names, input_names, row_names: host-side names (paths like "ground/walk").
    """

    clip: jax.Array
    loop: jax.Array
    entry: jax.Array
    source: jax.Array
    destination: jax.Array
    cond_input: jax.Array
    cond_op: jax.Array
    cond_threshold: jax.Array
    exit_time: jax.Array
    duration: jax.Array
    offset: jax.Array
    can_self: jax.Array
    input_low: jax.Array
    input_high: jax.Array
    input_probability: jax.Array
    input_flag: jax.Array
    speed_index: jax.Array
    direction_index: jax.Array
    flag_index: jax.Array
    command_interval: jax.Array
    random_start: bool = struct.field(pytree_node=False)
    leaf_names: tuple[str, ...] = struct.field(pytree_node=False)
    input_names: tuple[str, ...] = struct.field(pytree_node=False)
    row_names: tuple[str, ...] = struct.field(pytree_node=False)

    def leaf(self, name: str) -> int:
        """Index of a leaf by path ("ground/walk")."""
        return self.leaf_names.index(name)

    def inputs(self, **values: float) -> jax.Array:
        """An input vector [I] from named values (unnamed ones 0), for scripted play."""
        unknown = set(values) - set(self.input_names)
        if unknown:
            raise KeyError(f"unknown inputs {sorted(unknown)} (known: {', '.join(self.input_names)})")
        return jnp.asarray([float(values.get(n, 0.0)) for n in self.input_names], jnp.float32)


@dataclasses.dataclass
class _Row:
    source: list[int]
    destination: int
    conditions: tuple[Condition, ...]
    spec: TransitionSpec
    rank: int
    order: int
    name: str


def compile_state_machine(config: StateMachineConfig, clip_names: Sequence[str], cyclic: Sequence[bool], dt: float) -> StateMachine:
    """Flatten `config` into a `StateMachine` over a `ClipLibrary` whose clips are
    `clip_names` (with their `cyclic` flags), stepped every `dt` seconds (host side)."""
    src = config.source
    clip_names = list(clip_names)
    inputs = {x.name: i for i, x in enumerate(config.inputs)}
    if len(inputs) != len(config.inputs):
        raise _fail(src, "inputs", "input names must be unique")
    leaves: list[tuple[str, StateSpec]] = []
    nodes: dict[str, tuple[MachineSpec | StateSpec, str | None]] = {}  # path -> (spec, parent path)

    def walk(m: MachineSpec, path: str, parent: str | None):
        nodes[path] = (m, parent)
        names = [s.name for s in m.states] + [c.name for c in m.machines]
        dup = {n for n in names if names.count(n) > 1} | ({"any", "exit"} & set(names))
        if dup:
            raise _fail(src, f"machine {path}", f"duplicate or reserved state name {short(min(dup), 60)}")
        for s in m.states:
            p = f"{path}/{s.name}"
            if s.clip not in clip_names:
                raise _fail(src, f"state {p}", f"unknown clip {short(s.clip, 60)} (loaded: {', '.join(clip_names)})")
            if s.loop and not cyclic[clip_names.index(s.clip)]:
                raise _fail(src, f"state {p}", f"loop: true but clip {short(s.clip, 60)} is not cyclic")
            nodes[p] = (s, path)
            leaves.append((p, s))
        for c in m.machines:
            walk(c, f"{path}/{c.name}", path)

    walk(config.root, "root", None)
    for path, (spec, _) in nodes.items():
        if isinstance(spec, MachineSpec) and not any(p.startswith(path + "/") for p, _ in leaves):
            raise _fail(src, f"machine {path}", "has no states")
    leaf_index = {p: i for i, (p, _) in enumerate(leaves)}

    def leaves_under(path: str) -> list[int]:
        return [i for p, i in leaf_index.items() if p == path or p.startswith(path + "/")]

    def check(where: str, conditions: tuple[Condition, ...]):
        for c in conditions:
            if c.input not in inputs:
                raise _fail(src, where, f"bad condition: unknown input {short(c.input, 60)} (inputs: {', '.join(inputs)})")

    def resolve(machine: str, name: str, where: str, seen: tuple = ()) -> list[tuple[tuple[Condition, ...], int]]:
        """(extra conditions, leaf) choices for going to `name` inside `machine`, in order."""
        if (machine, name) in seen:
            raise _fail(src, where, f"entry/exit cycle through {machine}/{name}")
        seen = seen + ((machine, name),)
        if name == "exit":
            spec, parent = nodes[machine]
            if parent is None:
                return resolve(machine, "", where, seen)  # the root's exit re-enters its entry
            return resolve(parent, spec.exit or "", where, seen)  # no `exit`: the parent's entry
        path = machine if name == "" else f"{machine}/{name}"
        if path not in nodes:
            known = [s.name for s in nodes[machine][0].states] + [c.name for c in nodes[machine][0].machines]
            raise _fail(src, where, f"unknown state {short(name, 60)} in {machine} (known: {', '.join(known + ['exit'])})")
        spec = nodes[path][0]
        if isinstance(spec, StateSpec):
            return [((), leaf_index[path])]
        out = []
        for i, e in enumerate(spec.entry):
            check(f"machine {path} entry {i}", e.conditions)
            out += [(e.conditions + extra, leaf) for extra, leaf in resolve(path, e.destination, f"machine {path} entry {i}", seen)]
        return out

    rows: list[_Row] = []
    for path, (spec, _) in list(nodes.items()):
        if not isinstance(spec, MachineSpec):
            continue
        depth = path.count("/")
        for i, t in enumerate(spec.transitions):
            where = f"machine {path} transition {i} ({t.source} -> {t.destination})"
            check(where, t.conditions)
            if t.source == "any":
                source, rank = leaves_under(path), -1
            elif t.source in ("exit",) or f"{path}/{t.source}" not in nodes or "/" in t.source:
                known = [s.name for s in spec.states] + [c.name for c in spec.machines]
                raise _fail(src, where, f"unknown state {short(t.source, 60)} in {path} (known: {', '.join(known + ['any'])})")
            else:
                node = nodes[f"{path}/{t.source}"][0]
                source = leaves_under(f"{path}/{t.source}")
                rank = depth if isinstance(node, MachineSpec) else 1000
            dest_path = path
            for part in t.destination.split("/")[:-1]:  # "ground/run": walk down, resolve the last
                if f"{dest_path}/{part}" not in nodes or not isinstance(nodes[f"{dest_path}/{part}"][0], MachineSpec):
                    raise _fail(src, where, f"unknown state {short(t.destination, 60)} in {path}")
                dest_path = f"{dest_path}/{part}"
            for extra, leaf in resolve(dest_path, t.destination.split("/")[-1], where):
                name = f"{path}: {t.source} -> {t.destination}" + (f" (entry {leaves[leaf][0].removeprefix('root/')})" if extra else "")
                rows.append(_Row(source, leaf, t.conditions + extra, t, rank, len(rows), name))
    rows.sort(key=lambda r: (r.spec.priority, r.rank, r.order))

    S, R = len(leaves), len(rows)
    K = max([len(r.conditions) for r in rows] + [1])
    source = np.zeros((max(R, 1), S), bool)
    cond_input = np.zeros((max(R, 1), K), np.int32)
    cond_op = np.zeros((max(R, 1), K), np.int32)
    cond_threshold = np.zeros((max(R, 1), K), np.float32)
    for r, row in enumerate(rows):
        source[r, row.source] = True
        for k, c in enumerate(row.conditions):
            cond_input[r, k], cond_op[r, k], cond_threshold[r, k] = inputs[c.input], OPS.index(c.op), c.threshold
    # A machine with no transitions keeps one inert row (no source) so the tables never have size 0.
    pad = [] if R else [0]
    root_entry = resolve("root", "", "machine root entry")[-1][1]

    def index(name: str | None, flag: bool) -> int:
        if name is None:
            return -1
        if name not in inputs or (flag and config.inputs[inputs[name]].kind != "flag"):
            raise _fail(src, "flags" if flag else "velocity", f"unknown {'flag ' if flag else ''}input {short(name, 60)} (inputs: {', '.join(inputs)})")
        return inputs[name]

    flag_index = [index(f, True) for f in config.flags] + [-1] * (NUM_FLAGS - len(config.flags))
    interval = np.maximum(1, np.round(np.asarray(config.command_interval) / dt)).astype(np.int32)
    return StateMachine(
        clip=jnp.asarray([clip_names.index(s.clip) for _, s in leaves], jnp.int32),
        loop=jnp.asarray([cyclic[clip_names.index(s.clip)] if s.loop is None else s.loop for _, s in leaves], bool),
        entry=jnp.int32(root_entry),
        source=jnp.asarray(source),
        destination=jnp.asarray([r.destination for r in rows] + pad, jnp.int32),
        cond_input=jnp.asarray(cond_input),
        cond_op=jnp.asarray(cond_op),
        cond_threshold=jnp.asarray(cond_threshold),
        exit_time=jnp.asarray([-1.0 if r.spec.exit_time is None else r.spec.exit_time for r in rows] + pad, jnp.float32),
        duration=jnp.asarray([r.spec.duration for r in rows] + pad, jnp.float32),
        offset=jnp.asarray([r.spec.offset for r in rows] + pad, jnp.float32),
        can_self=jnp.asarray([r.spec.can_self for r in rows] + pad, bool),
        input_low=jnp.asarray([x.low for x in config.inputs], jnp.float32),
        input_high=jnp.asarray([x.high for x in config.inputs], jnp.float32),
        input_probability=jnp.asarray([x.probability for x in config.inputs], jnp.float32),
        input_flag=jnp.asarray([x.kind == "flag" for x in config.inputs]),
        speed_index=jnp.int32(index(config.speed_input, False)),
        direction_index=jnp.int32(index(config.direction_input, False)),
        flag_index=jnp.asarray(flag_index, jnp.int32),
        command_interval=jnp.asarray(interval, jnp.int32),
        random_start=config.start == "random",
        leaf_names=tuple(p.removeprefix("root/") for p, _ in leaves),
        input_names=tuple(inputs),
        row_names=tuple(r.name for r in rows),
    )


def load_state_machine(path: str | os.PathLike, clip_names: Sequence[str], cyclic: Sequence[bool], dt: float) -> StateMachine:
    """`load_state_machine_config` then `compile_state_machine`."""
    return compile_state_machine(load_state_machine_config(path), clip_names, cyclic, dt)


# ----------------------------------------------------------------------------------------------
# Device side
# ----------------------------------------------------------------------------------------------


class StateMachineState(struct.PyTreeNode):
    """One reference character driven by a state machine.

    current: the playing leaf's playback (clip, frame, root offset); source: the outgoing
    leaf's playback during a cross-fade (equal to current otherwise); leaf, source_leaf: [];
    elapsed: [] frames played in the current leaf (normalised time = elapsed / period);
    weight: [] cross-fade weight of current, 0 -> 1 (1: no fade); rate: [] weight per step;
    inputs: [I] the command in force; timer: [] steps until the next random command; key.
    """

    current: PlaybackState
    source: PlaybackState
    leaf: jax.Array
    source_leaf: jax.Array
    elapsed: jax.Array
    weight: jax.Array
    rate: jax.Array
    inputs: jax.Array
    timer: jax.Array
    key: jax.Array


def _period(library: ClipLibrary, clip: jax.Array) -> jax.Array:
    """Frames per normalised unit: a cyclic clip plays 0..T-2 and wraps; a one-shot ends at T-1."""
    return jnp.maximum(library.num_frames[clip] - 1, 1).astype(jnp.float32)


def _advance(library: ClipLibrary, play: PlaybackState, loop: jax.Array) -> PlaybackState:
    """One frame on: looping leaves wrap with the root carried forward, others hold their last frame."""
    n = library.num_frames[play.clip]
    nxt = play.frame + 1
    wrap = loop & (nxt >= n - 1)
    return PlaybackState(
        clip=play.clip,
        frame=jnp.where(wrap, 0, jnp.minimum(nxt, n - 1)),
        offset=jnp.where(wrap, planar.compose(play.offset, library.cycle[play.clip]), play.offset),
    )


def _root_xy(library: ClipLibrary, play: PlaybackState) -> jax.Array:
    """[2] world root position of a playback (`playback_pose`'s, without the rest of the pose)."""
    q = library.qpos[play.clip, play.frame, :2]
    c, s = jnp.cos(play.offset[2]), jnp.sin(play.offset[2])
    return jnp.stack([c * q[0] - s * q[1], s * q[0] + c * q[1]]) + play.offset[:2]


def _draw_command(machine: StateMachine, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(inputs [I], steps until the next command) drawn at random."""
    k_value, k_flag, k_timer = jax.random.split(key, 3)
    value = jax.random.uniform(k_value, machine.input_low.shape, minval=machine.input_low, maxval=machine.input_high)
    flag = jax.random.uniform(k_flag, machine.input_low.shape) < machine.input_probability
    timer = jax.random.randint(k_timer, (), machine.command_interval[0], machine.command_interval[1] + 1)
    return jnp.where(machine.input_flag, flag.astype(jnp.float32), value), timer


def _enter(library: ClipLibrary, machine: StateMachine, leaf: jax.Array, frame: jax.Array, align: jax.Array) -> PlaybackState:
    """The playback of `leaf` at `frame` whose root sits at `align` (x, y, yaw)."""
    clip = machine.clip[leaf]
    q = library.qpos[clip, frame]
    yaw = align[2] - quat.yaw(q[3:7])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    xy = align[:2] - jnp.stack([c * q[0] - s * q[1], s * q[0] + c * q[1]])
    return PlaybackState(clip=clip, frame=frame, offset=jnp.concatenate([xy, yaw[None]]))


def state_machine_enter(library: ClipLibrary, machine: StateMachine, leaf: jax.Array, frame: jax.Array, key: jax.Array) -> StateMachineState:
    """A reference character playing `leaf` from `frame`, no fade, the root at the clip's own
    position, under a random command (scripted play replaces it with its own inputs)."""
    key, k_cmd = jax.random.split(key)
    inputs, timer = _draw_command(machine, k_cmd)
    leaf, frame = jnp.asarray(leaf, jnp.int32), jnp.asarray(frame, jnp.int32)
    play = PlaybackState(clip=machine.clip[leaf], frame=frame, offset=jnp.zeros(3, jnp.float32))
    one = jnp.ones((), jnp.float32)
    return StateMachineState(play, play, leaf, leaf, frame.astype(jnp.float32), one, one, inputs, timer, key)


def state_machine_reset(library: ClipLibrary, machine: StateMachine, key: jax.Array) -> StateMachineState:
    """A fresh reference character: the root entry's default leaf at its first frame, or (random
    start) a random leaf at a random frame (reference state initialisation); a random command."""
    key, k_leaf, k_frame = jax.random.split(key, 3)
    if machine.random_start:
        leaf = jax.random.randint(k_leaf, (), 0, machine.clip.shape[0])
        frame = jax.random.randint(k_frame, (), 0, library.num_frames[machine.clip[leaf]] - 1)
    else:
        leaf, frame = machine.entry, jnp.int32(0)
    return state_machine_enter(library, machine, leaf, frame, key)


def _holds(machine: StateMachine, inputs: jax.Array) -> jax.Array:
    """[R] whether every condition of each row holds."""
    x = inputs[machine.cond_input]
    t = machine.cond_threshold
    op = machine.cond_op
    ok = jnp.select([op == 1, op == 2, op == 3, op == 4], [x > t, x >= t, x < t, x <= t], True)
    return ok.all(axis=-1)


def fired_transition(library: ClipLibrary, machine: StateMachine, state: StateMachineState, inputs: jax.Array) -> jax.Array:
    """[] the row that fires at `state` under `inputs` (-1: none): the first valid in priority order."""
    norm = state.elapsed / _period(library, state.current.clip)
    e = machine.exit_time
    looped = machine.loop[state.leaf] & (e < 1.0)
    exit_ok = (e < 0.0) | jnp.where(looped, norm - jnp.floor(norm) >= e, norm >= e - 1e-6)
    valid = machine.source[:, state.leaf] & _holds(machine, inputs) & exit_ok & (machine.can_self | (machine.destination != state.leaf))
    valid = valid & (state.weight >= 1.0)
    return jnp.where(valid.any(), jnp.argmax(valid), -1)


def state_machine_step(library: ClipLibrary, machine: StateMachine, state: StateMachineState, inputs: jax.Array) -> StateMachineState:
    """One control step under explicit `inputs` [I]: both playbacks advance, a running fade
    moves on, then (no fade running) the first valid transition fires."""
    current = _advance(library, state.current, machine.loop[state.leaf])
    source = _advance(library, state.source, machine.loop[state.source_leaf])
    weight = state.weight + state.rate
    weight = jnp.where(weight >= 1.0 - 1e-5, 1.0, weight)  # float sums of 1/n steps land just short of 1
    # During a fade the two roots are kept on one point that moves by the blend of the clips'
    # own steps; lerping positions instead would drag the root by the growing gap between them.
    a, b = _root_xy(library, source), _root_xy(library, current)
    meet = (1.0 - weight) * a + weight * b
    fading = state.weight < 1.0
    source = source._replace(offset=jnp.where(fading, source.offset.at[:2].add(meet - a), source.offset))
    current = current._replace(offset=jnp.where(fading, current.offset.at[:2].add(meet - b), current.offset))
    state = state.replace(current=current, source=source, elapsed=state.elapsed + 1.0, weight=weight, inputs=inputs)
    row = fired_transition(library, machine, state, inputs)
    fire = row >= 0
    r = jnp.maximum(row, 0)
    dest = machine.destination[r]
    dest_clip = machine.clip[dest]
    start = jnp.where(machine.offset[r] == SYNC, state.elapsed / _period(library, current.clip) % 1.0, machine.offset[r])
    frame = jnp.minimum(jnp.floor(start * _period(library, dest_clip)).astype(jnp.int32), library.num_frames[dest_clip] - 1)
    q, _ = playback_pose(library, current)
    entered = _enter(library, machine, dest, frame, jnp.concatenate([q[:2], quat.yaw(q[3:7])[None]]))
    steps = machine.duration[r] / library.dt
    pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(fire, x, y), a, b)
    current = pick(entered, current)
    source = pick(state.current, source)
    leaf = jnp.where(fire, dest, state.leaf)
    source_leaf = jnp.where(fire, state.leaf, state.source_leaf)
    weight = jnp.where(fire, jnp.where(steps > 0, 0.0, 1.0), weight)
    # Outside a fade the source mirrors the current playback (so a later fade starts from it).
    settled = weight >= 1.0
    return state.replace(
        current=current,
        source=jax.tree.map(lambda c, s: jnp.where(settled, c, s), current, source),
        leaf=leaf,
        source_leaf=jnp.where(settled, leaf, source_leaf),
        elapsed=jnp.where(fire, frame.astype(jnp.float32), state.elapsed),
        weight=weight,
        rate=jnp.where(fire, jnp.where(steps > 0, 1.0 / jnp.maximum(steps, 1e-6), 1.0), state.rate),
    )


def state_machine_step_random(library: ClipLibrary, machine: StateMachine, state: StateMachineState) -> StateMachineState:
    """One control step under the random command generator: when its timer runs out a new
    command is drawn (from the state's key), then `state_machine_step`."""
    key, sub = jax.random.split(state.key)
    drawn, interval = _draw_command(machine, sub)
    due = state.timer <= 1
    inputs = jnp.where(due, drawn, state.inputs)
    state = state.replace(key=key, timer=jnp.where(due, interval, state.timer - 1))
    return state_machine_step(library, machine, state, inputs)


def blend_poses(a: tuple[jax.Array, jax.Array], b: tuple[jax.Array, jax.Array], weight: jax.Array, rate: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The pose `weight` of the way from a to b ((qpos [nq], qvel [nv]) each): root position
    and hinges linear, root quaternion normalised lerp (b's sign flipped to a's hemisphere),
    velocities linear plus `rate` (weight per second) times the positional difference."""
    (qa, va), (qb, vb) = a, b
    w = weight
    qbq = jnp.where(jnp.dot(qa[3:7], qb[3:7]) < 0.0, -qb[3:7], qb[3:7])
    rot = (1.0 - w) * qa[3:7] + w * qbq
    qpos = ((1.0 - w) * qa + w * qb).at[3:7].set(rot / jnp.linalg.norm(rot))
    dq = jnp.concatenate([qb[:3] - qa[:3], qb[7:] - qa[7:]])
    qvel = (1.0 - w) * va + w * vb
    qvel = qvel.at[:3].add(rate * dq[:3]).at[6:].add(rate * dq[3:])
    return qpos, qvel


def state_machine_pose(library: ClipLibrary, state: StateMachineState) -> tuple[jax.Array, jax.Array]:
    """The reference ragdoll's (qpos [nq], qvel [nv]): the cross-fade of source and current."""
    rate = jnp.where(state.weight < 1.0, state.rate / library.dt, 0.0)
    return blend_poses(playback_pose(library, state.source), playback_pose(library, state.current), state.weight, rate)


def desired_velocity(library: ClipLibrary, machine: StateMachine, state: StateMachineState) -> jax.Array:
    """[2] world: the commanded speed along the reference's heading turned by the commanded
    direction (zero without a speed input)."""
    q = library.qpos[state.current.clip, state.current.frame]
    heading = quat.yaw(q[3:7]) + state.current.offset[2]
    speed = jnp.where(machine.speed_index >= 0, state.inputs[jnp.maximum(machine.speed_index, 0)], 0.0)
    turn = jnp.where(machine.direction_index >= 0, state.inputs[jnp.maximum(machine.direction_index, 0)], 0.0)
    return speed * jnp.stack([jnp.cos(heading + turn), jnp.sin(heading + turn)])


def flags(machine: StateMachine, state: StateMachineState) -> jax.Array:
    """[NUM_FLAGS] the button flags the observation sees (0 where unassigned)."""
    return jnp.where(machine.flag_index >= 0, state.inputs[jnp.maximum(machine.flag_index, 0)], 0.0)


def state_machine_done(library: ClipLibrary, machine: StateMachine, state: StateMachineState) -> jax.Array:
    """Whether the machine is stuck: a one-shot leaf at its last frame that nothing left (no fade)."""
    end = state.current.frame >= library.num_frames[state.current.clip] - 1
    return ~machine.loop[state.leaf] & end & (state.weight >= 1.0)


def state_machine_start(library: ClipLibrary, machine: StateMachine, playback: PlaybackState, key: jax.Array) -> StateMachineState:
    """A reference character at a clip frame: the first leaf playing `playback.clip` from its
    frame (the root entry's first frame when no leaf plays that clip), a random command."""
    plays = machine.clip == playback.clip
    leaf = jnp.where(plays.any(), jnp.argmax(plays), machine.entry)
    frame = jnp.where(plays.any(), playback.frame, 0)
    return state_machine_enter(library, machine, leaf, frame, key)


def make_state_machine(library: ClipLibrary, machine: StateMachine) -> KinematicController:
    """The state machine as a `KinematicController` (its state a `StateMachineState`, its inputs
    the machine's input vector): `step(state)` follows the random command generator,
    `step(state, inputs)` the given inputs."""

    def step(state, inputs=None):
        if inputs is None:
            return state_machine_step_random(library, machine, state)
        return state_machine_step(library, machine, state, jnp.asarray(inputs, jnp.float32))

    return KinematicController(
        reset=lambda key: state_machine_reset(library, machine, key),
        start=lambda playback, key: state_machine_start(library, machine, playback, key),
        step=step,
        pose=lambda state: state_machine_pose(library, state),
        done=lambda state: state_machine_done(library, machine, state),
        desired_velocity=lambda state: desired_velocity(library, machine, state),
        flags=lambda state: flags(machine, state),
        inputs=machine.input_names,
        playing=lambda state: state.current,
        translate=lambda state, shift: state.replace(current=translate_playback(state.current, shift), source=translate_playback(state.source, shift)),
    )
