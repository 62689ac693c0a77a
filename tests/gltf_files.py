"""glTF files for tests: written from a JSON document and a binary buffer, and read back into them."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path


def write_gltf(path, doc, blob, how="data"):
    """`doc` at `path`: .glb with `blob` as its BIN chunk, or .gltf with a data URI ("data") or
    a .bin file beside it ("file")."""
    doc = json.loads(json.dumps(doc))
    if path.suffix == ".glb":
        text = json.dumps(doc).encode()
        text += b" " * (-len(text) % 4)
        blob += b"\0" * (-len(blob) % 4)
        head = struct.pack("<4sII", b"glTF", 2, 28 + len(text) + len(blob))
        path.write_bytes(head + struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(blob), b"BIN\0") + blob)
        return path
    if how == "file":
        (path.parent / "tiny data.bin").write_bytes(blob)
        doc["buffers"][0]["uri"] = "tiny%20data.bin"
    else:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    path.write_text(json.dumps(doc))
    return path


def read_glb(path: Path) -> tuple[dict, bytes]:
    """(JSON document, BIN chunk) of a .glb."""
    data = path.read_bytes()
    (json_length,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + json_length])
    (bin_length,) = struct.unpack_from("<I", data, 20 + json_length)
    return doc, data[28 + json_length : 28 + json_length + bin_length]
