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


def hyperparameters(run_dir) -> list[dict]:
    """The hyperparameters of each session_start_info in run_dir/tensorboard, as {key: value}."""
    from tensorboardX.proto.plugin_hparams_pb2 import HParamsPluginData

    out = []
    for event in tensorboard_events(run_dir):
        for v in event.summary.value:
            if v.tag == "_hparams_/session_start_info":
                data = HParamsPluginData.FromString(v.metadata.plugin_data.content)
                out.append({k: getattr(p, p.WhichOneof("kind")) for k, p in data.session_start_info.hparams.items()})
    return out


def texts(run_dir, tag: str) -> list[str]:
    """The text summaries under `tag` in run_dir/tensorboard."""
    return [v.tensor.string_val[0].decode() for e in tensorboard_events(run_dir) for v in e.summary.value if v.tag.startswith(tag)]
