"""Reading the Weights & Biases transaction log (`run-<id>.wandb`) an offline run writes (tests of
the W&B logger): W&B's LevelDB-style framing (a 7-byte file header, 32 KiB blocks of records with a
7-byte header: crc32, u16 length, type full/first/middle/last) around protobuf `Record`s."""

import struct

BLOCK = 32768
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def wandb_records(path) -> list:
    """Every Record in one `run-<id>.wandb` file, in order."""
    from wandb.proto.wandb_internal_pb2 import Record

    data = path.read_bytes()
    assert data[:4] == b":W&B", path
    records, pending, pos = [], b"", 7
    while pos + 7 <= len(data):
        left = BLOCK - pos % BLOCK
        length, kind = struct.unpack_from("<HB", data, pos + 4)
        if left < 7 or (length == 0 and kind == 0):  # a block's padding
            pos += left
            continue
        chunk = data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        pending = chunk if kind in (FULL, FIRST) else pending + chunk
        if kind in (FULL, LAST):
            records.append(Record.FromString(pending))
    return records


def wandb_history(run_dir) -> list[dict]:
    """The history rows (`run.log` calls) of every offline W&B run under run_dir/wandb, oldest
    first, as {key: value decoded from JSON}."""
    import json

    rows = []
    for path in sorted((run_dir / "wandb").glob("offline-run-*/run-*.wandb")):
        for record in wandb_records(path):
            if record.WhichOneof("record_type") == "history":
                rows.append({item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item})
    return rows


def wandb_config(run_dir) -> dict:
    """The config of the newest offline W&B run under run_dir/wandb ({key: value})."""
    import json

    path = max((run_dir / "wandb").glob("offline-run-*/run-*.wandb"))
    config = {}
    for record in wandb_records(path):
        kind = record.WhichOneof("record_type")
        updates = record.run.config.update if kind == "run" else record.config.update if kind == "config" else ()
        config |= {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in updates}
    return config
