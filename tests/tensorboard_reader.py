"""Read scalars back from TensorBoard event files (the record format: length, crc, event, crc)."""

import struct
from collections import defaultdict
from pathlib import Path


def scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboardX.proto import event_pb2

    out = defaultdict(list)
    for path in sorted(Path(folder).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        while data:
            n = struct.unpack("<Q", data[:8])[0]
            ev = event_pb2.Event.FromString(data[12:12 + n])
            for v in ev.summary.value:
                if v.HasField("simple_value"):
                    out[v.tag].append((ev.step, v.simple_value))
            data = data[12 + n + 4:]
    return dict(out)
