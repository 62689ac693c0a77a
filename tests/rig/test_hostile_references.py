"""Untrusted rig files stay in their folder (issue 30), and a skinless glTF reads (issue 31).

Each hostile file is built in a temporary folder from the bundled rigs, beside a secret file
outside the rig's folder; whatever the file references, the import (or the writer `play` uses)
is refused with one line naming the file and the reference, and nothing of the secret (or of
/etc/passwd) appears in an error or an output. Also: files that never end (/dev/zero, a FIFO),
YAML alias bombs in a state machine, a viewer title that would end its data element, joint
names with control characters.
"""

from __future__ import annotations

import base64
import contextlib
import importlib.util
import json
import os
import re
import signal
import sys
import time
import urllib.parse
from pathlib import Path

import mujoco
import numpy as np
import pytest
from pxr import Sdf, UsdUtils
from shared_data import DATA

from physanim_jax.kinematic.controllers import DEFAULT_STATE_MACHINE
from physanim_jax.kinematic.state_machine import StateMachineError, load_state_machine_config
from physanim_jax.play.rollout import play_result
from physanim_jax.play.view import write_view
from physanim_jax.play.write import write_tracks
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.ragdoll.builder import _element_id
from physanim_jax.rig import gltf, loaders, skeleton
from physanim_jax.rig.fbx import load_fbx
from physanim_jax.rig.skeleton import RigImportError
from physanim_jax.rig.usd import load_usd

CESIUM_GLB = DATA / "gltf" / "CesiumMan.glb"
CMU_GLB = DATA / "gltf" / "cmu_131_01_walk_blender.glb"
SECRET = b"TOPSECRET-do-not-copy-4f1c9e"
PASSWD = b"root:x:0:0"  # /etc/passwd's first entry


@pytest.fixture
def folders(tmp_path):
    """(rig folder, secret file): the secret two levels above the folder, a link to it inside."""
    secret = tmp_path / "secret.txt"
    secret.write_bytes(SECRET * 20_000)  # longer than any buffer read here
    rig = tmp_path / "user" / "rig"
    rig.mkdir(parents=True)
    (rig / "link.bin").symlink_to(secret)
    return rig, secret


def outside_references(secret: Path) -> list[str]:
    """References to files outside the rig folder: absolute, percent-encoded, relative, linked."""
    return ["/etc/passwd", "%2Fetc%2Fpasswd", "../../secret.txt", "..%2F..%2Fsecret.txt", str(secret), urllib.parse.quote(str(secret)), "link.bin"]


def assert_refused(e: pytest.ExceptionInfo, path: Path, reference: str) -> None:
    """One line naming the file and the reference, nothing of the secret or /etc/passwd."""
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg, msg
    assert reference[:40] in msg, msg
    assert not leaks(msg.encode()), msg


def leaks(data: bytes) -> bool:
    """Whether `data` holds the secret or /etc/passwd, as they are or in a base64 data URI."""
    decoded = [base64.b64decode(m) for m in re.findall(rb"data:[^;\"]*;base64,([A-Za-z0-9+/=]+)", data)]
    return any(SECRET[:12] in d or PASSWD in d for d in [data, *decoded])


@contextlib.contextmanager
def deadline(seconds: int):
    """TimeoutError instead of a test that hangs reading a file that never ends."""

    def fail(*_):
        raise TimeoutError(f"still reading after {seconds} s")

    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def write_glb(path: Path, raw: dict, buffers: list[bytes]) -> Path:
    """`raw` as a .glb (buffer 0 its BIN chunk) or .gltf (buffers as data URIs) at `path`."""
    path.write_bytes(gltf._encode(json.loads(json.dumps(raw)), buffers, path.suffix))
    return path


def cesium_with(folder: Path, edit, name: str = "cesium.glb") -> Path:
    """CesiumMan in `folder` with `edit(raw)` applied to its JSON."""
    f = gltf._read_file(str(CESIUM_GLB))
    raw = json.loads(json.dumps(f.raw))
    edit(raw)
    return write_glb(folder / name, raw, f.buffers)


def external_buffer(folder: Path, uri: str, name: str = "cesium.gltf") -> Path:
    """CesiumMan as a .gltf whose one buffer is the file at `uri`; the real bytes beside it as cesium.bin."""
    f = gltf._read_file(str(CESIUM_GLB))
    (folder / "cesium.bin").write_bytes(f.buffers[0])
    raw = json.loads(json.dumps(f.raw))
    raw["buffers"] = [{"byteLength": len(f.buffers[0]), "uri": uri}]
    (folder / name).write_text(json.dumps(raw))
    return folder / name


# --- 1. glTF images ----------------------------------------------------------------------


def test_image_outside_the_folder_is_refused_on_import(folders):
    folder, secret = folders
    for k, uri in enumerate(outside_references(secret)):
        path = cesium_with(folder, lambda raw, uri=uri: raw["images"].append({"uri": uri}), f"image{k}.glb")
        with pytest.raises(RigImportError, match="image 1") as e:
            loaders.load(path)
        assert_refused(e, path, uri)


def test_play_output_embeds_only_images_the_importer_reads(folders, tmp_path):
    """`physanim play`'s glTF writer (`write_tracks`) on a character whose file changed since
    it was imported: a new image outside the folder is refused, nothing is written; an image
    beside the file is embedded as it is."""
    folder, secret = folders
    (folder / "skin texture.png").write_bytes(b"\x89PNG not really")
    path = cesium_with(folder, lambda raw: raw["images"].append({"uri": "skin%20texture.png"}))
    rig, motions = loaders.load(path)
    out = tmp_path / "out.glb"
    write_tracks(rig, {"simulated": motions[0]}, out)
    images = gltf._read_file(str(out)).raw["images"]
    assert base64.b64decode(images[1]["uri"].split(",", 1)[1]) == b"\x89PNG not really" and not leaks(out.read_bytes())
    for suffix in (".glb", ".gltf"):
        for uri in outside_references(secret):
            cesium_with(folder, lambda raw, uri=uri: raw["images"].extend([{"uri": "skin%20texture.png"}, {"uri": uri}]))
            hostile = tmp_path / f"hostile{suffix}"
            with pytest.raises(RigImportError, match="image 2") as e:
                write_tracks(rig, {"simulated": motions[0]}, hostile)
            assert_refused(e, path, uri)
            assert not hostile.exists()


# --- 2. and 3. glTF buffers ----------------------------------------------------------------


def test_buffer_outside_the_folder_is_refused(folders):
    folder, secret = folders
    uris = outside_references(secret) + ["../../../../etc/passwd", "../../proc/self/environ", "%2Fproc%2Fself%2Fenviron"]
    for uri in uris:
        path = external_buffer(folder, uri)
        with pytest.raises(RigImportError, match="buffer 0") as e:
            loaders.load(path)
        assert_refused(e, path, uri)


def test_buffer_in_the_folder_or_below_is_read(folders):
    folder, _ = folders
    (folder / "bin").mkdir()
    (folder / "bin" / "cesium man.bin").write_bytes(gltf._read_file(str(CESIUM_GLB)).buffers[0])
    for uri in ("cesium.bin", "./bin/cesium%20man.bin", "bin/../cesium.bin"):
        rig, motions = loaders.load(external_buffer(folder, uri))
        assert rig.num_joints == 19 and len(motions) == 1


def test_buffer_that_never_ends_is_refused_at_once(folders):
    folder, _ = folders
    os.mkfifo(folder / "fifo.bin")
    (folder / "zero.bin").symlink_to("/dev/zero")
    cases = {"/dev/zero": "outside", "%2Fdev%2Fzero": "outside", "../../../../../../../../dev/zero": "outside",
             "zero.bin": "outside", "fifo.bin": "not a regular file"}  # fmt: skip
    for uri, why in cases.items():
        path = external_buffer(folder, uri)
        start = time.perf_counter()
        with deadline(20), pytest.raises(RigImportError, match=why) as e:
            loaders.load(path)
        assert time.perf_counter() - start < 5
        assert_refused(e, path, uri)


def test_buffer_file_shorter_than_declared_or_too_big(folders, monkeypatch):
    folder, _ = folders
    path = external_buffer(folder, "cesium.bin")
    (folder / "cesium.bin").write_bytes(b"\0" * 1000)
    with pytest.raises(RigImportError, match=r"buffer 0: 'cesium.bin' holds 1,000 bytes, 462,572 are declared"):
        loaders.load(path)
    monkeypatch.setattr(skeleton, "LIMITS", skeleton.ImportLimits(max_file_bytes=100))
    with pytest.raises(RigImportError, match=r"buffer 0: declared as 462,572 bytes; at most"):
        loaders.load(path)


# --- 4. USD layers and FBX media ------------------------------------------------------------


def arm_with(folder: Path, name: str, arcs: str) -> Path:
    """skinnedArm.usda in `folder` with composition `arcs` added to its stage metadata."""
    text = (DATA / "usd" / "skinnedArm.usda").read_text().replace("upAxis = 'Y'", f"upAxis = 'Y'\n    {arcs}", 1)
    (folder / name).write_text(text)
    return folder / name


def test_usd_layer_outside_the_folder_is_refused(folders):
    folder, secret = folders
    outside = secret.with_name("outside.usda")
    outside.write_text(f'#usda 1.0\ndef "{SECRET.decode().replace("-", "_")}" {{}}\n')
    (folder / "outside_link.usda").symlink_to(outside)
    (folder / "inner.usda").write_text("#usda 1.0\n(\n    subLayers = [@../../outside.usda@]\n)\n")
    for k, (arcs, reference) in enumerate([
        ("subLayers = [@../../outside.usda@]", "../../outside.usda"),
        (f"subLayers = [@{outside}@]", str(outside)),
        ("subLayers = [@outside_link.usda@]", "outside_link.usda"),
        ("subLayers = [@/etc/passwd@]", "/etc/passwd"),
        ("subLayers = [@./inner.usda@]", "../../outside.usda"),  # a layer inside, composing one outside
    ]):  # fmt: skip
        path = arm_with(folder, f"arm{k}.usda", arcs)
        with pytest.raises(RigImportError, match="is outside the file's folder") as e:
            load_usd(path)
        assert_refused(e, path, reference)
    (folder / "local.usda").write_text('#usda 1.0\ndef "Local" {}\n')
    rig, motions = load_usd(arm_with(folder, "arm_ok.usda", "subLayers = [@local.usda@]"))
    assert rig.num_joints == 3 and len(motions) == 1
    # A package's own layers are inside it.
    (folder / "root.usda").write_text('#usda 1.0\n(\n    subLayers = [@./arm_ok.usda@]\n    metersPerUnit = .01\n    upAxis = "Y"\n)\n')
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(folder / "root.usda")), str(folder / "arm.usdz"))
    rig, motions = load_usd(folder / "arm.usdz")
    assert rig.num_joints == 3 and len(motions) == 1


def test_usd_reference_and_payload_outside_are_refused(folders):
    folder, secret = folders
    secret.with_name("outside.usda").write_text('#usda 1.0\ndef "X" {}\n')
    text = (DATA / "usd" / "skinnedArm.usda").read_text()
    for k, arc in enumerate(["references = @../../outside.usda@</X>", "payload = @../../outside.usda@</X>"]):
        path = folder / f"ref{k}.usda"
        path.write_text(text.replace('def SkelRoot "Model" (', f'def SkelRoot "Model" (\n    {arc}', 1))
        with pytest.raises(RigImportError, match="outside.usda") as e:
            load_usd(path)
        assert_refused(e, path, "../../outside.usda")


def test_fbx_media_files_are_never_opened(folders):
    """ufbx records the file names of textures and videos but opens none: a FIFO it would block
    on and the secret, both named by an FBX file, are never read."""
    folder, secret = folders
    spec = importlib.util.spec_from_file_location("fuzz_importers", Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_importers.py")
    fuzz = sys.modules.setdefault("fuzz_importers", importlib.util.module_from_spec(spec))
    spec.loader.exec_module(fuzz)
    os.mkfifo(folder / "fifo.png")
    nodes = fuzz._fbx_walk(DATA / "fbx" / "cmu_131_01_walk_blender.fbx")
    objects = next(n for n in nodes if n[0] == "Objects")[2]
    for i, (relative, absolute) in enumerate([("fifo.png", folder / "fifo.png"), ("../../secret.txt", secret)]):
        names = [fuzz._n("FileName", str(absolute)), fuzz._n("RelativeFilename", relative)]
        objects.append(fuzz._n("Video", 990_001 + i, f"v{i}\x00\x01Video", "Clip", children=[fuzz._n("Type", "Clip"), *names]))
        objects.append(fuzz._n("Texture", 991_001 + i, f"t{i}\x00\x01Texture", "", children=names))
    path = folder / "walk.fbx"
    path.write_bytes(fuzz._fbx_binary(nodes))
    with deadline(30):
        rig, motions = load_fbx(path)
    assert rig.num_joints == 31 and len(motions) == 1 and not leaks(repr(dict(rig.source_info)).encode())


# --- 5. state machine YAML -----------------------------------------------------------------


def alias_bomb(levels: int = 9) -> str:
    """A YAML list of nested aliases: 9 levels of 9 make 9^9 (387 million) elements."""
    items = ["&a0 [" + ", ".join(["lol"] * 9) + "]"]
    items += [f"&a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]" for k in range(1, levels)]
    return "[" + ", ".join(items) + "]"


@pytest.mark.parametrize("key", ["start", "flags", "command_interval"])
def test_state_machine_alias_bomb_is_refused_at_once(tmp_path, key):
    path = tmp_path / "bomb.yaml"
    path.write_text(DEFAULT_STATE_MACHINE.read_text() + f"\n{key}: {alias_bomb()}\n")
    assert len(path.read_bytes()) < DEFAULT_STATE_MACHINE.stat().st_size + 3000
    start = time.perf_counter()
    with deadline(20), pytest.raises(StateMachineError, match="aliases .* are not read") as e:
        load_state_machine_config(path)
    assert time.perf_counter() - start < 2 and str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_state_machine_value_is_quoted_never_whole(tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text(DEFAULT_STATE_MACHINE.read_text() + f"\nstart: [{', '.join(['lol'] * 5000)}]\n")
    with pytest.raises(StateMachineError, match=r"start: must be 'entry' or 'random', got \['lol', 'lol'.*\.\.\.") as e:
        load_state_machine_config(path)
    assert len(str(e.value)) < len(str(path)) + 150
    path.write_bytes(b"inputs: []\n" + b"#" * 2**20)
    with pytest.raises(StateMachineError, match="file is over 1024 KiB"):
        load_state_machine_config(path)


# --- 6. the HTML viewer ----------------------------------------------------------------------


def test_viewer_title_cannot_end_its_data_element(tmp_path):
    rig, motions = gltf.load_gltf(CMU_GLB)
    ragdoll = build_ragdoll(rig, motions)
    q = np.tile(ragdoll.model.qpos0, (3, 1))
    result = play_result(ragdoll, q, q, np.zeros(3), 30.0, "walk")
    title = 'walk <!--<script> </script><script>alert(1)</script> & "'
    page = write_view(result, tmp_path / "v.html", title).read_text()
    data = page.split('<script type="application/json" id="data">', 1)[1].split("</script>", 1)[0]
    assert "<" not in data and json.loads(data)["title"] == title
    assert "<!--" not in page.split("<script", 1)[1]  # no comment opens inside any script


# --- 7. joint names with control characters ---------------------------------------------------


def test_joint_name_with_control_character_is_refused(folders):
    folder, _ = folders
    for name in ("leg\rjoint", "leg\njoint", "leg\x00joint", "leg\x1bjoint"):
        path = cesium_with(folder, lambda raw, name=name: raw["nodes"][4].update(name=name), "names.glb")
        with pytest.raises(RigImportError, match="holds a control character") as e:
            loaders.load(path)
        assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_missing_element_name_raises_instead_of_minus_one():
    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body name="b"><joint name="j"/><geom size="0.1"/></body></worldbody></mujoco>')
    assert _element_id(model, mujoco.mjtObj.mjOBJ_JOINT, "j") == 0
    with pytest.raises(ValueError, match="no joint named 'j\\\\n'"):
        _element_id(model, mujoco.mjtObj.mjOBJ_JOINT, "j\n")


# --- 8. (issue 31) a glTF skeleton without a skin --------------------------------------------


def skinless(source: Path, folder: Path) -> Path:
    """`source` without its skins (Blender's armature exported without a mesh)."""
    f = gltf._read_file(str(source))
    raw = json.loads(json.dumps(f.raw))
    del raw["skins"]
    for node in raw["nodes"]:
        node.pop("skin", None)
    return write_glb(folder / source.name, raw, f.buffers)


@pytest.mark.parametrize("source", [CESIUM_GLB, CMU_GLB], ids=["CesiumMan", "cmu_walk"])
def test_skinless_gltf_reads_the_animated_hierarchy(tmp_path, source):
    skinned, (clip,) = gltf.load_gltf(source)
    rig, (motion,) = gltf.load_gltf(skinless(source, tmp_path))
    # The same joints (the armature node above them folded into the root, Blender's lone
    # "neutral_bone" and CesiumMan's mesh left out), the "_end" tips as End Sites again.
    order = [rig.joint_names.index(n) for n in skinned.joint_names]
    parents = [rig.joint_names[p] if p >= 0 else None for p in rig.parents]
    assert [parents[j] for j in order] == [skinned.joint_names[p] if p >= 0 else None for p in skinned.parents]
    assert {skinned.joint_names[j] for j in skinned.end_sites} == {rig.joint_names[j] for j in rig.end_sites}
    assert rig.source_info["skin"] is None and rig.source_info["skins"] == 0
    np.testing.assert_allclose(skeleton.motion_fk(rig, motion)[0][:, order], skeleton.motion_fk(skinned, clip)[0], atol=1e-9)
    assert build_ragdoll(rig, [motion]).num_bodies == build_ragdoll(skinned, [clip]).num_bodies
