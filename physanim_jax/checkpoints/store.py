"""A run's checkpoints, one orbax step folder each, holding three items:

- "state": the whole `TrainState` pytree (parameters, Adam state, normaliser, every
  environment's state, episode tallies, key, iteration): resuming from it continues exactly.
- "config": the full `TrainConfig` as JSON.
- "character": what rebuilds the environment with no other file: the rig and its clips (exact
  JSON), the ragdoll's MJCF, observation layout and sizes.
- "progress": the run's bookkeeping as JSON: wall-clock seconds trained so far (what a time
  budget counts on resume) and the latest evaluation's figures.
- "checksum": SHA-256 digests of the state's arrays and of the config and character JSON,
  verified on every restore, so a damaged file is an error rather than a silently different
  state (orbax itself reads a flipped byte back as a plausible number). Checkpoints written
  before this item are read unverified.

orbax writes each step into a temporary folder and renames it when complete, so a crash never
leaves a half-written checkpoint that looks finished; older steps beyond `keep` are deleted only
after a newer one is finalised.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import sys
import threading
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from physanim_jax.errors import CheckpointError

ITEMS = ("state", "config", "character", "progress", "checksum")
REQUIRED_FILES = ("state/_METADATA", "state/manifest.ocdbt", "config/metadata", "character/metadata")
"""What a step folder must hold to be a checkpoint: looked for before orbax opens it (orbax's
failures on missing files arrive as tracebacks from its event loop at exit)."""


def _digest_arrays(flat: dict[str, Any]) -> str:
    """SHA-256 over the arrays' names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(flat):
        a = np.ascontiguousarray(np.asarray(flat[name]))
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _digest_json(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _host_readable(flat: dict[str, Any]) -> bool:
    """Whether this process holds every array whole (not so across hosts: those go unhashed)."""
    return all(getattr(a, "is_fully_addressable", True) for a in flat.values())


def _checksums(flat_state: dict[str, Any], config: dict, character: dict) -> dict:
    state = _digest_arrays(flat_state) if _host_readable(flat_state) else None
    return {"algorithm": "sha256", "state": state, "config": _digest_json(config), "character": _digest_json(character)}


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _name(path) -> str:
    def part(k):
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                return str(getattr(k, attr))
        return str(k)

    return ".".join(part(k) for k in path)


def _to_flat(tree: Any) -> dict[str, Any]:
    """Leaves by dotted path, typed PRNG keys as raw uint32 data, empty arrays left out: a flat
    dict is what orbax stores most plainly (it refuses zero-size arrays, such as the physics
    state of a model without actuator activations)."""
    out = {}
    for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if _is_key(x):
            x = jax.random.key_data(x)
        if int(np.prod(x.shape)) > 0:
            out[_name(path)] = x
    return out


def _abstract_flat(tree: Any) -> dict[str, jax.ShapeDtypeStruct]:
    def convert(x):
        data = jax.eval_shape(jax.random.key_data, x) if _is_key(x) else x
        return jax.ShapeDtypeStruct(data.shape, data.dtype, sharding=getattr(x, "sharding", None))

    return _to_flat(jax.tree.map(convert, tree))


def _from_flat(flat: dict[str, Any], like: Any) -> Any:
    def leaf(path, ref):
        name = _name(path)
        if name not in flat:  # an empty array
            return jax.numpy.zeros(ref.shape, ref.dtype)
        x = flat[name]
        return jax.random.wrap_key_data(x) if _is_key(ref) else x

    return jax.tree_util.tree_map_with_path(leaf, like)


class Checkpointer:
    """Save and restore a run's checkpoints under `directory` (created if missing)."""

    def __init__(self, directory: str | os.PathLike, keep: int = 3, read_only: bool = False):
        """read_only: only read (export, play): nothing is created or cleaned up, so a run still
        training in the same folder keeps its in-flight save."""
        self.directory = Path(directory).absolute()
        if read_only:
            options = ocp.CheckpointManagerOptions(create=False, read_only=True)
        else:
            # A save interrupted by a crash leaves a tmp folder, never a step; the trainer (the
            # only writer) removes such leftovers when it starts.
            options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, cleanup_tmp_directories=True)
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=ITEMS)
        self._quiet = _QuietSaves(enabled=not read_only)
        self._warned: list[int] = []

    def latest_step(self) -> int | None:
        """The newest finalised step, or None."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def all_steps(self) -> list[int]:
        """Finalised steps; numbered folders that are not checkpoints (no state, config and
        character) are left alone with a warning."""
        steps, foreign = [], []
        for step in sorted(self._manager.all_steps()):
            path = self._step_path(step)
            (steps if any((path / item).is_dir() for item in ITEMS) else foreign).append(step)
        if foreign and foreign != self._warned:
            self._warned = foreign
            logging.getLogger(__name__).warning(
                f"{self.directory}: ignoring {len(foreign)} numbered folder(s) that are not checkpoints: {foreign[:5]}"
            )
        return steps

    def _missing_file(self, step: int) -> str | None:
        path = self._step_path(step)
        return next((f for f in REQUIRED_FILES if not (path / f).is_file()), None)

    def save(self, step: int, state: Any, config: dict, character: dict, progress: dict | None = None) -> None:
        """Start saving `step` (asynchronously: the arrays are copied off the devices before
        this returns, so the caller may donate or overwrite them); `wait()` to finish."""
        flat = _to_flat(state)
        args = ocp.args.Composite(
            state=ocp.args.StandardSave(flat),
            config=ocp.args.JsonSave(config),
            character=ocp.args.JsonSave(character),
            progress=ocp.args.JsonSave(progress or {}),
            checksum=ocp.args.JsonSave(_checksums(flat, config, character)),
        )
        with self._writing():
            self._manager.save(step, args=args, force=True)

    def wait(self) -> None:
        with self._writing():
            self._manager.wait_until_finished()

    def close(self) -> None:
        try:
            with self._writing():
                self._manager.wait_until_finished()
                self._manager.close()
        finally:
            self._quiet.restore()

    @contextlib.contextmanager
    def _writing(self):
        """A save the disk refuses (full, read-only, no permission) surfaces here, in the main
        thread, as one CheckpointError naming the folder; anything else as it was raised."""
        try:
            yield
        except Exception as e:
            reason = _disk_error(e)
            if reason is None:
                raise
            quiet_teardown()
            raise CheckpointError(self.directory, f"cannot write a checkpoint: {reason}") from None

    def _step_path(self, step: int) -> Path:
        return self.directory / str(step)

    def _resolve(self, step: int | None) -> int:
        step = self.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(self.directory, "no checkpoint here")
        if step not in self._manager.all_steps():
            raise CheckpointError(self.directory, f"no checkpoint for step {step}; have {self.all_steps()}")
        missing = self._missing_file(step)
        if missing is not None:
            raise CheckpointError(self._step_path(step) / missing, "missing (a damaged or incomplete checkpoint)")
        return step

    def restore_metadata(self, step: int | None = None) -> tuple[int, dict, dict]:
        """(step, config dict, character dict) without the arrays (what export and play start from)."""
        step = self._resolve(step)
        try:
            out = self._manager.restore(
                step, args=ocp.args.Composite(config=ocp.args.JsonRestore(), character=ocp.args.JsonRestore())
            )
        except Exception as e:  # orbax raises many types for unreadable files; name the step
            raise CheckpointError(self._step_path(step), f"cannot read config/character: {type(e).__name__}: {e}") from e
        if not isinstance(out.config, dict) or not isinstance(out.character, dict):
            raise CheckpointError(self._step_path(step), "config or character item is missing or not a JSON object")
        expected = self._checksum(step)
        for item, value in (("config", out.config), ("character", out.character)):
            if expected.get(item) != _digest_json(value):
                raise CheckpointError(self._step_path(step) / item, "its checksum does not match what was saved (damaged file)")
        return step, out.config, out.character

    def _require(self, step: int, item: str) -> None:
        """A checkpoint of this version holds `item`; one without it is an earlier version's."""
        if not (self._step_path(step) / item).exists():
            raise CheckpointError(self._step_path(step), f"has no {item!r} item: written by an earlier physanim-jax version (or damaged); retrain, or read it with that version")

    def _checksum(self, step: int) -> dict:
        """The step's saved digests."""
        self._require(step, "checksum")
        try:
            out = self._manager.restore(step, args=ocp.args.Composite(checksum=ocp.args.JsonRestore()))
        except Exception as e:  # orbax raises many types for unreadable files; name the step
            raise CheckpointError(self._step_path(step) / "checksum", f"unreadable: {type(e).__name__}: {e}") from e
        if not isinstance(out.checksum, dict):
            raise CheckpointError(self._step_path(step) / "checksum", "not a JSON object (damaged file)")
        return out.checksum

    def _verify_state(self, step: int, flat: dict[str, Any]) -> None:
        expected = self._checksum(step)
        if expected.get("state") is None or not _host_readable(flat):
            return
        if expected["state"] != _digest_arrays(flat):
            raise CheckpointError(self._step_path(step) / "state", "its arrays do not match the checksum saved with them (damaged file)")

    def restore_progress(self, step: int | None = None) -> dict:
        """The step's "progress" item (training time so far)."""
        step = self._resolve(step)
        self._require(step, "progress")
        try:
            out = self._manager.restore(step, args=ocp.args.Composite(progress=ocp.args.JsonRestore()))
        except Exception as e:  # orbax raises many types for unreadable files; name the step
            raise CheckpointError(self._step_path(step), f"cannot read progress: {type(e).__name__}: {e}") from e
        if not isinstance(out.progress, dict):
            raise CheckpointError(self._step_path(step), "its progress item is not a JSON object")
        return out.progress

    def restore_subtree(self, like: dict, step: int | None = None) -> tuple[int, Any]:
        """(step, arrays) for part of the state without rebuilding the rest (export needs only
        the policy): `like` maps state fields to abstract trees, e.g. {"params": ...,
        "normalizer": ...}; the arrays come back as NumPy on the host, whatever devices saved them."""
        step = self._resolve(step)
        path = self._step_path(step)
        target = _abstract_flat(like)
        saved = _saved_leaves(path)
        wanted = {k: v for k, v in saved.items() if k in target}
        _check_compatible(path, wanted, target)
        device = jax.sharding.SingleDeviceSharding(jax.devices("cpu")[0])
        # Everything saved is restored (orbax's plain path), placed on the host CPU.
        full = {k: jax.ShapeDtypeStruct(tuple(m.shape), m.dtype, sharding=device) for k, m in saved.items()}
        restored = self._read_state(step, full)
        self._verify_state(step, restored)
        flat = {k: np.asarray(restored[k]) for k in target}
        _check_finite(path, flat)
        return step, _from_flat(flat, like)

    def restore(self, abstract_state: Any, step: int | None = None) -> tuple[int, Any, dict, dict]:
        """(step, state, config, character), the state restored onto `abstract_state`'s shapes,
        dtypes and shardings (e.g. `jax.eval_shape(trainer.init, key)` with shardings)."""
        step, config, character = self.restore_metadata(step)
        path = self._step_path(step)
        target = _abstract_flat(abstract_state)
        _check_compatible(path, _saved_leaves(path), target)
        restored = self._read_state(step, target)
        self._verify_state(step, restored)
        _check_finite(path, restored)
        return step, _from_flat(restored, abstract_state), config, character

    def _read_state(self, step: int, target: dict[str, jax.ShapeDtypeStruct]) -> dict[str, Any]:
        """The step's flat state restored onto `target`; unreadable files are a CheckpointError."""
        # When one read fails, orbax closes its event loop while the others are still in flight
        # on TensorStore's threads, and each prints its own failure (as an unraisable exception)
        # as it lands, possibly before this thread can react: so they are silenced before the
        # reads start, and given back only when they all succeed.
        hooks = sys.excepthook, sys.unraisablehook
        sys.excepthook = sys.unraisablehook = lambda *_: None
        try:
            out = self._manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))
        except Exception as e:  # orbax raises many types for damaged files; name the step
            quiet_teardown()
            # TensorStore's own text is a page of internals; its first words are enough.
            raise CheckpointError(
                self._step_path(step) / "state", f"cannot read its arrays (truncated or damaged files): {type(e).__name__}: {str(e)[:80]}"
            ) from e
        sys.excepthook, sys.unraisablehook = hooks
        return out.state


LOCK_NAME = "train.lock"
"""The file in a run folder its trainer holds an exclusive `flock` on while it runs."""


class RunLock:
    """The exclusive lock of a run folder, held by the one process training in it: a second
    trainer is refused with one line naming the holder (pid, host, start time). The kernel
    releases a `flock` when its process dies, so a run killed with -9 leaves no stale lock (the
    file it leaves is locked by nobody, and taken over). The file is removed on release."""

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_NAME
        self._file = None

    def __enter__(self) -> RunLock:
        import fcntl
        import socket
        import time

        self.run_dir.mkdir(parents=True, exist_ok=True)
        while True:
            f = open(self.path, "a+", encoding="utf-8")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = " ".join(f.read(500).split()) or "a process that has not said who it is yet"
                f.close()
                problem = f"another physanim train is using this run folder ({holder}); wait for it to end or use another folder"
                raise CheckpointError(self.run_dir, problem) from None
            # A holder releasing it removes the file: a lock taken on the removed file guards nothing, so take the new one.
            try:
                same = os.stat(self.path).st_ino == os.fstat(f.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            f.close()
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()}, since {time.strftime('%Y-%m-%d %H:%M:%S %Z')}\n")
        f.flush()
        self._file = f
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            # Removed while still held, so no other process can lock the file on its way out.
            try:
                self.path.unlink()
            except OSError:
                pass
            self._file.close()
            self._file = None


def _disk_error(e: BaseException) -> str | None:
    """Why the disk refused a write, when that is what `e` (or an exception it chains) says:
    an OSError's own text, or the errno TensorStore quotes ([os_error_code='28']); else None."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno is not None:
            return os.strerror(e.errno)
        code = re.search(r"os_error_code='(\d+)'", str(e))
        if code:
            return os.strerror(int(code.group(1)))
        e = e.__cause__ or e.__context__
    return None


class _QuietSaves:
    """While a trainer's checkpointer is open: a save that fails in orbax's background threads
    logs each thread's traceback (absl ERROR records) and TensorStore's threads print "Event loop
    is closed" for the writes cut short, hundreds of lines before the error reaches the main
    thread (`Checkpointer._writing`, which says it in one line). Both are held back; other
    records and exceptions pass."""

    def __init__(self, enabled: bool):
        self._logger = logging.getLogger("absl")
        self._hook = sys.excepthook
        self.enabled = enabled
        if enabled:
            self._logger.addFilter(self._filter)
            sys.excepthook = self._excepthook

    def _filter(self, record: logging.LogRecord) -> bool:
        return not (record.levelno >= logging.ERROR and record.exc_info and "orbax" in record.pathname)

    def _excepthook(self, kind, value, tb):
        if not (kind is RuntimeError and "Event loop is closed" in str(value)):
            self._hook(kind, value, tb)

    def restore(self) -> None:
        if self.enabled:
            self.enabled = False
            self._logger.removeFilter(self._filter)
            if sys.excepthook == self._excepthook:
                sys.excepthook = self._hook


def _local_parts(leaf: Any) -> list[np.ndarray]:
    """The leaf whole, or (an array spread over processes) the shards this process holds."""
    if getattr(leaf, "is_fully_addressable", True):
        return [np.asarray(leaf)]
    return [np.asarray(shard.data) for shard in leaf.addressable_shards]


def _check_finite(path: Path, flat: dict[str, Any]) -> None:
    for name, leaf in flat.items():
        parts = _local_parts(leaf)
        if np.issubdtype(parts[0].dtype, np.floating) and not all(np.all(np.isfinite(a)) for a in parts):
            # NaN cannot come from a healthy run: the env scores blown-up physics as zeros.
            raise CheckpointError(path, f"the state's {name} holds non-finite values (corrupted)")


def _saved_leaves(path: Path) -> dict[str, Any]:
    """The step's saved state leaves (name -> array metadata), read without the arrays."""
    try:
        meta = ocp.PyTreeCheckpointer().metadata(path / "state")
        saved = getattr(getattr(meta, "item_metadata", meta), "tree", meta)
    except Exception as e:
        raise CheckpointError(path, f"cannot read the state's metadata: {type(e).__name__}: {e}") from e
    if not isinstance(saved, dict):
        raise CheckpointError(path, "the state's metadata is unreadable (corrupted, or not a physanim-jax checkpoint)")
    return saved


def _check_compatible(path: Path, saved: dict[str, Any], target: dict[str, Any]) -> None:
    """The saved leaves must be the target's, with its shapes, or say where they differ."""
    missing = sorted(set(target) - set(saved))
    extra = sorted(set(saved) - set(target))
    if missing or extra:
        raise CheckpointError(
            path, f"incompatible state: missing {missing[:5]}, unexpected {extra[:5]} (another env, network or version?)"
        )
    for k, t in target.items():
        shape = tuple(getattr(saved[k], "shape", ()) or ())
        if shape != tuple(t.shape):
            raise CheckpointError(path, f"incompatible state: {k} has shape {shape}, this run expects {tuple(t.shape)}")


def quiet_teardown() -> None:
    """After a checkpoint error, orbax may leave reads in flight whose failures print at exit
    (unawaited coroutines, "Event loop is closed" in its threads, asyncio's "exception was never
    retrieved" log records): pages of TensorStore text after the one line that matters. A
    command about to exit with that line calls this first."""
    sys.unraisablehook = lambda *_: None
    threading.excepthook = lambda *_: None
    sys.excepthook = lambda *_: None  # TensorStore's own threads report through PyErr_Print
    logging.getLogger("asyncio").disabled = True
