"""Reading the TensorBoard event files a run writes (tests of the metrics and the checkpoint render)."""

import struct


def tensorboard_events(run_dir) -> list:
    """Every Event in run_dir/tensorboard, decoded from the TFRecord framing (u64 length, u32 crc, data, u32 crc)."""
    from tensorboardX.proto.event_pb2 import Event

    files = sorted((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    events = []
    for path in files:
        data = path.read_bytes()
        pos = 0
        while pos < len(data):
            (length,) = struct.unpack_from("<Q", data, pos)
            events.append(Event.FromString(data[pos + 12 : pos + 12 + length]))
            pos += 12 + length + 4
    return events
