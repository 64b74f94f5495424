"""Files: measurement logs (``logs``, ``docs/log-format.md``), world files
(``world_file``, ``docs/world-format.md``), per-step records of runs (``records``) and
atomic writes (``files``)."""

from topo_slam.io.files import atomic_write, write_text
from topo_slam.io.logs import (
    FORMAT_VERSION,
    NPZ_FORMAT,
    SUFFIXES,
    MeasurementLog,
    from_walk,
    log_format,
    read_jsonl,
    read_log,
    read_npz,
    write_jsonl,
    write_log,
    write_npz,
)
from topo_slam.io.records import COLUMNS, Record, load_record
from topo_slam.io.world_file import load_world, save_world

__all__ = [
    "COLUMNS",
    "FORMAT_VERSION",
    "NPZ_FORMAT",
    "SUFFIXES",
    "MeasurementLog",
    "Record",
    "atomic_write",
    "from_walk",
    "load_record",
    "load_world",
    "log_format",
    "read_jsonl",
    "read_log",
    "read_npz",
    "save_world",
    "write_jsonl",
    "write_log",
    "write_npz",
    "write_text",
]
