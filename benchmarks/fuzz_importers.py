"""Fuzz the rig importers: mutated BVH, USD (.usda) and DeepMimic files, each in a child process.

  python benchmarks/fuzz_importers.py [--cases 200] [--seed 0] [--format bvh usd deepmimic] [--data DIR]

Per format, the fixed pathological files (deep and wide hierarchies, huge frame counts and times,
extreme units and numbers, binary garbage) plus --cases random mutations of a small real file
(byte flips, truncations, number replacements, deleted or duplicated lines and tokens, inserted
garbage). Each case runs in a forked child under a 60 s timeout and a 2 GB address-space cap
(RLIMIT_AS) and must either be rejected with a `RigImportError` of one line that names the file,
or load and give a ragdoll whose MJCF MuJoCo loads and steps 50 times with finite state.
Prints per-format counts (rejected with one line, accepted and stable, failures with their
mutation) and a summary line; exits 1 if any case failed.

`tests/rig/test_fuzz.py` runs the same cases in-process, fewer of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import re
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FORMATS = ("bvh", "usd", "deepmimic")
TIMEOUT_S = 60.0
MEMORY_CAP = 2 * 2**30
STEPS = 50


@dataclasses.dataclass(frozen=True)
class Case:
    """One file set to import: `files` (name -> content) written into a folder, `rig` and `motions`
    naming which of them `physanim_jax.rig.load` gets, `scale` its argument."""

    fmt: str
    what: str
    files: dict[str, bytes]
    rig: str
    motions: tuple[str, ...] = ()
    scale: float | None = None


def _variant(case: Case, what: str, files: dict[str, bytes], **changes) -> Case:
    """`case` with some files replaced (the others kept) and a new description."""
    return dataclasses.replace(case, what=what, files={**case.files, **files}, **changes)


# ------------------------------------------------------------------------------ base files


def base_files(data: Path = DATA) -> dict[str, Case]:
    """Per format, the small real file set the random mutations start from."""
    walk = (data / "bvh" / "cmu_131_01_walk.bvh").read_text()
    head, frames = walk.split("MOTION", 1)
    # Every 10th frame at a tenth of the rate: a 12-frame walk that still moves every joint.
    rows = [ln for ln in frames.splitlines()[3:] if ln.strip()][:120:10]
    bvh = f"{head}MOTION\nFrames: {len(rows)}\nFrame Time: 0.083333\n" + "\n".join(rows) + "\n"
    clip = json.loads((data / "deepmimic" / "motions" / "humanoid3d_walk.txt").read_text())
    clip["Frames"] = clip["Frames"][:10]
    return {
        "bvh": Case("bvh", "base", {"walk.bvh": bvh.encode()}, "walk.bvh"),
        "usd": Case("usd", "base", {"arm.usda": (data / "usd" / "skinnedArm.usda").read_bytes()}, "arm.usda"),
        "deepmimic": Case(
            "deepmimic",
            "base",
            {"humanoid3d.txt": (data / "deepmimic" / "humanoid3d.txt").read_bytes(), "walk.txt": json.dumps(clip, indent=1).encode()},
            "humanoid3d.txt",
            ("walk.txt",),
        ),
    }


# ------------------------------------------------------------------------------ random mutations

_NUMBER = re.compile(rb"-?\d*\.?\d+(?:[eE][-+]?\d+)?")
_EXTREMES = [b"0", b"-1", b"-7.5", b"1e-300", b"5e-324", b"1e300", b"1e308", b"-1e308", b"1e9", b"12345678901234567890"]
_NON_FINITE = {"json": [b"NaN", b"Infinity", b"-Infinity", b"1" + b"0" * 400], "text": [b"nan", b"inf", b"-inf"]}


def _flip(rng, b: bytes) -> tuple[str, bytes]:
    k = int(rng.integers(1, 6))
    out = bytearray(b)
    at = sorted(int(i) for i in rng.integers(0, len(b), k))
    for i in at:
        out[i] ^= int(rng.integers(1, 256))
    return f"{k} byte flips at {at}", bytes(out)


def _truncate(rng, b: bytes) -> tuple[str, bytes]:
    n = int(rng.integers(0, len(b)))
    return f"truncated to {n} bytes", b[:n]


def _number(rng, b: bytes, spellings: list[bytes]) -> tuple[str, bytes]:
    found = list(_NUMBER.finditer(b))
    if not found:
        return "no number to replace", b
    m = found[int(rng.integers(len(found)))]
    new = spellings[int(rng.integers(len(spellings)))]
    return f"number {m.group().decode()!r} at byte {m.start()} -> {new[:24].decode()}", b[: m.start()] + new + b[m.end() :]


def _lines(rng, b: bytes) -> tuple[str, bytes]:
    lines = b.split(b"\n")
    i = int(rng.integers(len(lines)))
    op = ("deleted", "duplicated", "swapped with the next")[int(rng.integers(3))]
    if op == "deleted":
        del lines[i]
    elif op == "duplicated":
        lines.insert(i, lines[i])
    elif i + 1 < len(lines):
        lines[i], lines[i + 1] = lines[i + 1], lines[i]
    return f"line {i + 1} {op}", b"\n".join(lines)


def _tokens(rng, b: bytes) -> tuple[str, bytes]:
    parts = re.split(rb"(\s+)", b)
    words = [i for i in range(0, len(parts), 2) if parts[i]]
    if not words:
        return "no token to change", b
    i = words[int(rng.integers(len(words)))]
    word = parts[i][:24].decode(errors="replace")
    if rng.random() < 0.5:
        parts[i] = b""
        return f"token {word!r} deleted", b"".join(parts)
    parts[i] = parts[i] + b" " + parts[i]
    return f"token {word!r} duplicated", b"".join(parts)


def _garbage(rng, b: bytes) -> tuple[str, bytes]:
    at, n = int(rng.integers(0, len(b))), int(rng.integers(1, 64))
    return f"{n} random bytes inserted at {at}", b[:at] + rng.bytes(n) + b[at:]


def mutate(rng: np.random.Generator, base: Case) -> Case:
    """One random mutation of one file of `base` (for DeepMimic, the character or the clip)."""
    name = list(base.files)[int(rng.integers(len(base.files)))]
    content = base.files[name]
    spellings = _EXTREMES + _NON_FINITE["json" if base.fmt == "deepmimic" else "text"]
    ops: list[Callable] = [_flip, _truncate, lambda r, c: _number(r, c, spellings), _lines, _tokens, _garbage]
    what, new = ops[int(rng.integers(len(ops)))](rng, content)
    if rng.random() < 0.2:  # a second, independent change now and then
        more, new = _number(rng, new, spellings)
        what = f"{what}; {more}"
    return _variant(base, f"{name}: {what}", {name: new})


# ------------------------------------------------------------------------------ fixed pathological files


def _replace(case: Case, name: str, old: bytes, new: bytes, what: str) -> Case:
    """`case` with the first `old` in file `name` replaced by `new`."""
    content = case.files[name]
    assert old in content, (name, old)
    return _variant(case, what, {name: content.replace(old, new, 1)})


def _bvh_tree(n: int, chain: bool, frames: int = 3, seed: int = 0) -> bytes:
    """A BVH of n joints, 0.1 apart: one chain (each joint the child of the last) or a root with
    n - 1 children, its frames random rotations of up to 30 degrees."""
    root = "ROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    joint = "JOINT j{}\n{{\nOFFSET 0 0.1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
    site = "End Site\n{\nOFFSET 0 0.1 0\n}\n"
    if chain:
        body = root + "".join(joint.format(i) for i in range(1, n)) + site + "}\n" * n
    else:
        body = root + "".join(joint.format(i) + site + "}\n" for i in range(1, n)) + "}\n"
    rng = np.random.default_rng(seed)
    values = np.concatenate([np.zeros((frames, 6)), rng.uniform(-30, 30, (frames, 3 * (n - 1)))], axis=1)
    rows = "\n".join(" ".join(f"{v:.2f}" for v in row) for row in values)
    return f"HIERARCHY\n{body}MOTION\nFrames: {frames}\nFrame Time: 0.033333\n{rows}\n".encode()


def fixed_bvh(base: Case) -> list[Case]:
    n = "walk.bvh"
    cases = [
        _variant(base, f"{'chain' if chain else 'root with children'}, {k} joints", {n: _bvh_tree(k, chain)})
        for k, chain in ((10_000, True), (129, True), (60, True), (10_000, False), (513, False), (100, False))
    ]
    for v in (b"1000000000", b"9" * 5000, b"100000"):
        cases.append(_replace(base, n, b"Frames: 12", b"Frames: " + v, f"Frames: {v[:20].decode()}"))
    for v in (b"1e300", b"1e-300", b"5e-324", b"0.0001", b"2", b"0.001"):
        cases.append(_replace(base, n, b"Frame Time: 0.083333", b"Frame Time: " + v, f"Frame Time: {v.decode()}"))
    for v in (b"-1e308", b"1e300", b"1e9", b"1e-300"):
        cases.append(_replace(base, n, b"OFFSET 0.00000 0.00000 0.00000", b"OFFSET 0 " + v + b" 0", f"Hips OFFSET y {v.decode()}"))
        cases.append(_replace(base, n, b"\n5.2300 ", b"\n" + v + b" ", f"root x position {v.decode()} in frame 0"))
    cases += [
        _replace(base, n, b"CHANNELS 3", b"CHANNELS 999999999", "CHANNELS 999999999"),
        _replace(base, n, b"CHANNELS 3", b"CHANNELS 7", "CHANNELS 7"),
        _variant(base, "empty file", {n: b""}),
        _variant(base, "UTF-16 text", {n: base.files[n].decode().encode("utf-16")}),
    ]
    cases += [_variant(base, f"scale={s}", {}, scale=s) for s in (0.0, -1.0, float("nan"), float("inf"), 1e12)]
    return cases


def _usd_tree(n: int, chain: bool) -> bytes:
    """A Y-up stage: a Skeleton of n joints 2 units apart (one chain, or a root with n - 1 children)
    and a SkelAnimation turning the second joint over 10 time codes."""
    tokens = ["r"]
    for i in range(1, n):
        tokens.append(f"{tokens[-1]}/j" if chain else f"r/c{i}")
    rest = ", ".join(f"((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,{0 if i == 0 else 2},0,1))" for i in range(n))
    joints = ", ".join(f'"{t}"' for t in tokens)
    return f"""#usda 1.0
(
    metersPerUnit = 0.01
    upAxis = "Y"
)
def SkelRoot "Model"
{{
    def Skeleton "Skel" (prepend apiSchemas = ["SkelBindingAPI"])
    {{
        uniform token[] joints = [{joints}]
        uniform matrix4d[] restTransforms = [{rest}]
        def SkelAnimation "Anim" {{
            uniform token[] joints = ["{tokens[1]}"]
            float3[] translations = [(0,2,0)]
            quatf[] rotations.timeSamples = {{ 1: [(1,0,0,0)], 10: [(0.7071,0.7071,0,0)] }}
            half3[] scales = [(1,1,1)]
        }}
        rel skel:animationSource = </Model/Skel/Anim>
    }}
}}
""".encode()


def fixed_usd(base: Case) -> list[Case]:
    n = "arm.usda"
    cases = [
        _variant(base, f"{'chain' if chain else 'root with children'}, {k} joints", {n: _usd_tree(k, chain)})
        for k, chain in ((2000, True), (200, True), (40, True), (10_000, False), (100, False))
    ]
    for v in (b"0", b"-1", b"nan", b"inf", b"1e-30", b"1e30"):
        cases.append(_replace(base, n, b"metersPerUnit = .01", b"metersPerUnit = " + v, f"metersPerUnit {v.decode()}"))
    for v in (b"1e-9", b"1e12", b"0", b"-24", b"1000"):
        cases.append(_replace(base, n, b"upAxis = 'Y'", b"upAxis = 'Y'\n    timeCodesPerSecond = " + v, f"timeCodesPerSecond {v.decode()}"))
    for v in (b"1000000000", b"1e15", b"1e300", b"1.000000000001", b"1.1", b"-1e9"):
        cases.append(_replace(base, n, b"10: [(0.7071", v + b": [(0.7071", f"last time sample at {v.decode()}"))
    hand_rest = b"(0,0,2,1))\n        ]\n\n        def SkelAnimation"  # the last restTransforms matrix
    for v in (b"1e308", b"-1e308", b"1e9", b"nan", b"1e-300"):
        cases.append(_replace(base, n, hand_rest, hand_rest.replace(b"(0,0,2,1)", b"(0,0," + v + b",1)"), f"Hand rest z {v.decode()}"))
    no_rest = _replace(base, n, b"uniform matrix4d[] restTransforms", b"uniform matrix4d[] unusedTransforms", "no restTransforms")
    elbow_bind = b"((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,2,1)),\n            ((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,4,1))"
    cases += [
        _replace(base, n, b"(0,0,2,1)),\n            ((1,0,0,0)", b"(0,0,2,1e9)),\n            ((1,0,0,0)", "Elbow rest w 1e9 (a scale)"),
        _replace(base, n, b"uniform matrix4d[] restTransforms", b"uniform float[] restTransforms", "restTransforms typed float[]"),
        no_rest,
        _replace(no_rest, n, elbow_bind, b"((0,0,0,0),(0,0,0,0),(0,0,0,0),(0,0,0,0))" + elbow_bind[elbow_bind.index(b"),\n") + 1 :],
                 "no restTransforms, singular Elbow bindTransforms"),
        _replace(base, n, b'uniform token[] joints = ["Shoulder"', b'uniform int[] joints = [1', "joints typed int[]"),
        _replace(base, n, b"half3[] scales = [(1,1,1)]", b"half3[] scales = [(0,0,0)]", "zero joint scale"),
        _replace(base, n, b"float3[] translations = [(0,0,2)]", b"float3[] translations = [(0,0,1e30)]", "translation 1e30"),
        _variant(base, "binary garbage", {n: np.random.default_rng(1).bytes(4096)}),
        _variant(base, "usda header, then garbage", {n: b"#usda 1.0\n" + np.random.default_rng(2).bytes(2048)}),
        _variant(base, "UTF-16 text", {n: base.files[n].decode().encode("utf-16")}),
    ]
    return cases


def _dm_tree(n: int, parent_of: Callable[[int], int]) -> list[dict]:
    """DeepMimic joints 0..n-1 (0 the root, the others spherical, 0.1 m apart) under `parent_of`."""
    return [{"ID": i, "Name": f"j{i}", "Type": "none" if i == 0 else "spherical", "Parent": parent_of(i), "AttachY": 0.1} for i in range(n)]


def fixed_deepmimic(base: Case) -> list[Case]:
    c, m = "humanoid3d.txt", "walk.txt"
    clip, char = json.loads(base.files[m]), json.loads(base.files[c])

    def character(what: str, joints: list[dict]) -> Case:
        """A character of bare joints and a 3-frame clip of it in the rest pose."""
        frame = [0.033332, 0, 0.9, 0, 1, 0, 0, 0] + [1, 0, 0, 0] * (len(joints) - 1)
        files = {c: json.dumps({"Skeleton": {"Joints": joints}}).encode(), m: json.dumps({"Loop": "none", "Frames": [frame] * 3}).encode()}
        return _variant(base, what, files)

    def frames(what: str, edit: Callable[[list], list]) -> Case:
        return _variant(base, what, {m: json.dumps({**clip, "Frames": edit(clip["Frames"])}).encode()})

    def dt(k: int, v: float) -> Callable[[list], list]:
        return lambda fs: [[v] + f[1:] if i == k else f for i, f in enumerate(fs)]

    def edited(what: str, section: str, index: int, key: str, value: float) -> Case:
        """The character with one key of one joint ("Joints") or body ("BodyDefs") set to `value`."""
        entries = char["Skeleton"]["Joints"] if section == "Joints" else char["BodyDefs"]
        entries = [dict(e, **{key: value}) if i == index else e for i, e in enumerate(entries)]
        data = {**char, "Skeleton": {"Joints": entries}} if section == "Joints" else {**char, "BodyDefs": entries}
        return _variant(base, what, {c: json.dumps(data).encode()})

    cases = [
        character("chain, 10,000 joints", _dm_tree(10_000, lambda i: i - 1)),
        character("chain, 200 joints", _dm_tree(200, lambda i: i - 1)),
        character("chain, 30 joints", _dm_tree(30, lambda i: i - 1)),
        character("root with 10,000 children", _dm_tree(10_000, lambda i: 0 if i else -1)),
        character("a 100-joint Parent cycle", _dm_tree(101, lambda i: -1 if i == 0 else (i % 100) + 1)),
    ]
    cases += [frames(f"dt {v:g} in frame 3", dt(3, v)) for v in (1e6, 1e308, 1e-300, 5e-324, 1e-4, 2.0, -1.0, 0.0)]
    cases += [
        frames("last dt 1e308", dt(9, 1e308)),
        frames("one frame, dt 1e-300", lambda fs: [[1e-300] + fs[0][1:]]),
        frames("one frame, dt 0", lambda fs: [[0.0] + fs[0][1:]]),
        frames("root x 1e5 m", lambda fs: [[f[0], 1e5] + f[2:] for f in fs]),
        _variant(base, "100,000-deep JSON motion", {m: b"[" * 100_000 + b"]" * 100_000}),
        _variant(base, "100,000-deep JSON character", {c: b'{"Skeleton": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"}),
        _replace(base, m, b"0.033332", b"1" + b"0" * 400, "integer of 400 digits in a frame"),
        _variant(base, "binary garbage character", {c: np.random.default_rng(3).bytes(4096)}),
        _replace(base, c, b'"root"', b'"r\xf6ot"', "Latin-1 byte in the character"),
        _variant(base, "UTF-16 clip", {m: base.files[m].decode().encode("utf-16")}),
    ]
    # BodyDefs 3 is right_hip's capsule, 5 right_ankle's box; joint 4 is right_knee.
    bodies = (("Param0", 3, -0.1), ("Param0", 3, 0.0), ("Param0", 3, 1e308), ("Param1", 3, float("nan")), ("Param2", 5, -1.0), ("AttachX", 3, -1e308))
    for key, index, v in bodies:
        cases.append(edited(f"BodyDefs {index} {key} {v:g}", "BodyDefs", index, key, v))
    for key, v in (("AttachY", -1e308), ("AttachY", 1e300), ("AttachY", 1e5), ("AttachThetaX", 1e300), ("AttachY", 1e-300)):
        cases.append(edited(f"right_knee {key} {v:g}", "Joints", 4, key, v))
    cases.append(edited(FLOOR_NAME, "Joints", 2, "Name", "floor"))
    return cases


# Body geoms take their joints' names: a joint named like the floor geom once made MjSpec raise.
FLOOR_NAME = "neck renamed 'floor' (the name the ragdoll's floor geom would take)"


FIXED = {"bvh": fixed_bvh, "usd": fixed_usd, "deepmimic": fixed_deepmimic}


def cases(fmt: str, random_cases: int, seed: int, data: Path = DATA) -> list[Case]:
    """The fixed pathological cases of `fmt`, then `random_cases` seeded random mutations."""
    base = base_files(data)[fmt]
    rng = np.random.default_rng([seed, FORMATS.index(fmt)])
    return FIXED[fmt](base) + [mutate(rng, base) for _ in range(random_cases)]


# ------------------------------------------------------------------------------ judging one case


def write_case(case: Case, folder: Path) -> tuple[Path, list[Path]]:
    """The case's files in `folder`; (rig path, motion paths)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, content in case.files.items():
        (folder / name).write_bytes(content)
    return folder / case.rig, [folder / p for p in case.motions]


def _rejection(e: Exception, paths: list[Path]) -> tuple[str, str]:
    """("rejected", message) for a one-line, bounded message that names one of `paths`, else a failure."""
    from physanim_jax.rig.skeleton import LIMITS

    msg = str(e)
    named = next((p for p in map(str, paths) if msg.startswith(p + " ") or msg.startswith(p + ":")), None)
    if "\n" in msg or named is None or len(msg) > len(named) + LIMITS.max_message:
        return "failure", f"RigImportError not one bounded line naming the file: {msg[:400]!r}"
    if "MemoryError" in msg:
        return "failure", f"ran out of memory: {msg}"
    return "rejected", msg


def judge(rig_path: Path, motion_paths: list[Path], scale: float | None = None) -> tuple[str, str]:
    """("rejected", message), ("accepted", summary) or ("failure", what went wrong) for one file set."""
    import mujoco

    from physanim_jax.ragdoll import build_ragdoll
    from physanim_jax.rig import RigImportError, load

    paths = [rig_path, *motion_paths]
    try:
        rig, motions = load(rig_path, motion_paths, scale=scale)
        ragdoll = build_ragdoll(rig, motions)
    except RigImportError as e:
        return _rejection(e, paths)
    except Exception as e:  # noqa: BLE001 - any other exception is what the fuzzer looks for
        return "failure", f"{type(e).__name__}: {' '.join(str(e).split())[:300]}"
    try:
        model = mujoco.MjModel.from_xml_string(ragdoll.xml)
        data = mujoco.MjData(model)
        for _ in range(STEPS):
            mujoco.mj_step(model, data)
    except Exception as e:  # noqa: BLE001
        return "failure", f"the ragdoll's MJCF does not load or step: {type(e).__name__}: {' '.join(str(e).split())[:300]}"
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        return "failure", f"non-finite state after {STEPS} steps"
    frames = sum(m.num_frames for m in motions)
    return "accepted", f"{rig.num_joints} joints, {ragdoll.num_bodies} bodies, {ragdoll.num_dof} hinges, {frames} frames"


def _child(case: Case, folder: str, conn) -> None:
    """Runs in the forked child: cap the address space, then judge the case and send the outcome."""
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))
    rig, motions = write_case(case, Path(folder))
    start = time.perf_counter()
    outcome = judge(rig, motions, case.scale)
    conn.send((*outcome, time.perf_counter() - start, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10))


def run_isolated(case: Case, folder: Path, ctx) -> tuple[str, str, float, float]:
    """(outcome, detail, seconds, peak RSS MB) of `case` in a forked child under the timeout and the
    memory cap; a child that hangs, crashes or dies of the cap is a failure."""
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(case, str(folder), send))
    start = time.perf_counter()
    proc.start()
    send.close()
    ready = recv.poll(TIMEOUT_S)  # also True, with nothing to read, when the child dies
    try:
        result = recv.recv() if ready else None
    except EOFError:
        result = None
    proc.join(5 if ready else 0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if result is None:
        why = f"no result in {TIMEOUT_S:.0f} s (hang?)" if not ready else f"child died with exit code {proc.exitcode}"
        return "failure", why, time.perf_counter() - start, 0.0
    return result


def _run(args) -> int:
    import physanim_jax.ragdoll  # noqa: F401  (imported once here; every forked child inherits it)
    import physanim_jax.rig.usd  # noqa: F401

    ctx = multiprocessing.get_context("fork")
    total = {"rejected": 0, "accepted": 0, "failure": 0}
    slowest, peak = 0.0, 0.0
    with tempfile.TemporaryDirectory(prefix="fuzz_importers_") as tmp:
        for fmt in args.format:
            counts = {"rejected": 0, "accepted": 0, "failure": 0}
            failures = []
            for i, case in enumerate(cases(fmt, args.cases, args.seed, Path(args.data))):
                outcome, detail, seconds, rss = run_isolated(case, Path(tmp) / f"{fmt}{i}", ctx)
                counts[outcome] += 1
                slowest, peak = max(slowest, seconds), max(peak, rss)
                if outcome == "failure":
                    failures.append(f"  FAIL {fmt} #{i} [{case.what}]: {detail}")
                if args.verbose:
                    print(f"  {fmt} #{i} {outcome:8s} {seconds:5.2f} s  [{case.what}] {detail[:160]}")
            n = sum(counts.values())
            print(
                f"{fmt:9s} {n:4d} cases: {counts['rejected']:4d} rejected with one line, "
                f"{counts['accepted']:4d} accepted and stable, {counts['failure']:3d} failures"
            )
            for line in failures:
                print(line)
            for k in total:
                total[k] += counts[k]
    n = sum(total.values())
    print(
        f"summary: {n} cases, {total['rejected']} rejected with one line, {total['accepted']} accepted and stable, "
        f"{total['failure']} failures; slowest {slowest:.2f} s, peak RSS {peak:.0f} MB (limits {TIMEOUT_S:.0f} s, {MEMORY_CAP // 2**20} MB)"
    )
    return 1 if total["failure"] else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=200, help="random mutations per format, besides the fixed cases (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--format", nargs="+", choices=FORMATS, default=list(FORMATS))
    parser.add_argument("--data", default=str(DATA), help=f"the shared data folder (default {DATA})")
    parser.add_argument("--verbose", action="store_true", help="print every case")
    return _run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
