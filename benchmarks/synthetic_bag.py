"""Long 1 kHz contract recordings for the replay benchmarks, made cheaply: 10 s of Table 5.1
case 9 simulated once, its four input topics' messages repeated with shifted stamps.

Written under /tmp (never the repository) and reused when already there.
"""
from __future__ import annotations

import shutil
import struct
import tempfile
from pathlib import Path

from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.io.recordings import REQUIRED, _typestore, write_recording

ROOT = Path(tempfile.gettempdir()) / "eha_fdd_bench"
TILE_S = 10


def contract_bag(minutes: float, storage: str) -> Path:
    """A recording of the four required topics only, ``minutes`` long (whole tiles of 10 s)."""
    path = ROOT / f"contract-{minutes:g}min-{storage}"
    done = path / "complete"
    if done.is_file():
        return path
    shutil.rmtree(path, ignore_errors=True)
    ROOT.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(dir=ROOT) as tmp:
        tile = write_recording(Path(tmp) / "tile", simulate(with_(table_case(9), start_s=17.0, end_s=17.0 + TILE_S)),
                               storage="mcap", with_optional=False)
        with Reader(tile) as reader:
            conns = [c for c in reader.connections if c.topic in REQUIRED]
            msgs = [(c.topic, log, bytearray(raw)) for c, log, raw in reader.messages(connections=conns)]
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        out = {t: writer.add_connection(t, mt, typestore=_typestore()) for t, (mt, _) in REQUIRED.items()}
        stamp = struct.Struct("<iI")                     # header.stamp: the first field after the CDR header
        for k in range(int(round(minutes * 60 / TILE_S))):
            shift = k * TILE_S * 1_000_000_000
            for topic, log, raw in msgs:
                sec, nsec = stamp.unpack_from(raw, 4)
                ns = sec * 1_000_000_000 + nsec + shift
                stamp.pack_into(raw, 4, ns // 1_000_000_000, ns % 1_000_000_000)
                writer.write(out[topic], log + shift, bytes(raw))
                stamp.pack_into(raw, 4, sec, nsec)
    done.write_text("")
    return path
