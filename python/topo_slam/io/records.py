"""Per-step records of a tracker run: columns plus metadata, saved as JSON or NPZ.

``topo_slam.experiments.run_tracker`` makes them; ``Record.to_frame()`` gives pandas.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["COLUMNS", "Record", "jsonable", "load_record", "typed_columns"]

# The record's columns, in order, with the type of their values.
_COLUMN_TYPES = {
    "step": int,
    "leaves": int,
    "created": int,
    "pruned_degree": int,
    "pruned_gate": int,
    "pruned_planarity": int,
    "pruned_posterior": int,
    "truth_rank": int,
    "truth_posterior": float,
    "truth_log_posterior": float,
    "best_is_truth": bool,
    "best_posterior": float,
    "best_vertices": int,
    "truth_vertices": int,
    "truth_d2_edge": float,
    "truth_d2_vertex": float,
    "truth_d2_odometry": float,
    "truth_d2_junction": float,
    "time": float,
}
COLUMNS = tuple(_COLUMN_TYPES)
_INT_COLUMNS = {c for c, t in _COLUMN_TYPES.items() if t is int}
_BOOL_COLUMNS = {c for c, t in _COLUMN_TYPES.items() if t is bool}


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return _clean_float(float(o))
    if isinstance(o, np.ndarray):
        return [_json_default(v) for v in o.tolist()] if o.dtype.kind == "f" else o.tolist()
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean_float(v: float):
    return v if math.isfinite(v) else None


def jsonable(obj):
    """Replace non-finite floats by None, recursively (strict JSON)."""
    if isinstance(obj, float):
        return _clean_float(obj)
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating,)):
        return _clean_float(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


@dataclass
class Record:
    """Per-step columns (``COLUMNS``, one entry per completed step) and metadata.

    ``truth_rank`` is 1 for the most probable leaf and 0 when the truth is not a leaf;
    ``truth_posterior`` is 0 and ``truth_log_posterior`` NaN then; ``truth_d2_*`` are NaN
    for a new element. ``time`` is the engine's time for the step (seconds). ``meta``
    holds the set-up and the outcome (``summary()``).
    """

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.columns["step"])

    def to_frame(self):
        """The columns as a ``pandas.DataFrame`` (pandas imported here)."""
        import pandas as pd

        return pd.DataFrame({k: self.columns[k] for k in COLUMNS})

    def summary(self) -> dict:
        """The outcome: one flat dict, as a sweep's row."""
        keys = (
            "steps",
            "steps_done",
            "peak_leaves",
            "final_leaves",
            "best_is_truth",
            "truth_survived",
            "truth_rank_final",
            "truth_posterior_final",
            "truth_lost_step",
            "truth_lost_by",
            "tracking_lost_step",
            "aborted_step",
            "limit_steps",
            "pruned_limit",
            "revivals",
            "replayed",
            "engine_time",
            "wall_time",
        )
        return {k: self.meta.get(k) for k in keys}

    # --- files ------------------------------------------------------------------------

    def save(self, path) -> Path:
        """Write to ``path``: ``.json`` (``{"meta": ..., "columns": {...}}``, strict JSON,
        NaN as null) or ``.npz`` (one array per column plus ``meta`` as a JSON string).

        Either loads into pandas: ``pd.DataFrame(json.load(f)["columns"])`` or
        ``pd.DataFrame({k: z[k] for k in z.files if k != "meta"})``; or use
        :func:`load_record` and ``to_frame()``.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            arrays: dict[str, Any] = dict(self.columns)
            arrays["meta"] = np.array(json.dumps(jsonable(self.meta)))
            np.savez_compressed(path, **arrays)
        elif path.suffix == ".json":
            doc = {"meta": jsonable(self.meta), "columns": jsonable(self.columns)}
            path.write_text(json.dumps(doc, allow_nan=False, default=_json_default))
        else:
            raise ValueError(f"unknown record format {path.suffix!r}; use .json or .npz")
        return path

    @classmethod
    def load(cls, path) -> Record:
        path = Path(path)
        if path.suffix == ".npz":
            with np.load(path) as z:
                meta = json.loads(str(z["meta"]))
                cols = {k: np.asarray(z[k]) for k in z.files if k != "meta"}
        elif path.suffix == ".json":
            doc = json.loads(path.read_text())
            meta, raw = doc["meta"], doc["columns"]
            cols = {}
            for k, v in raw.items():
                if k in _INT_COLUMNS:
                    cols[k] = np.asarray(v, dtype=np.int64)
                elif k in _BOOL_COLUMNS:
                    cols[k] = np.asarray(v, dtype=bool)
                else:
                    cols[k] = np.asarray([math.nan if x is None else x for x in v], dtype=float)
        else:
            raise ValueError(f"unknown record format {path.suffix!r}; use .json or .npz")
        return cls(typed_columns(cols), meta)


# Columns a record saved by an earlier release may lack: NaN at every step.
_NEWER_COLUMNS = ("truth_d2_odometry", "truth_d2_junction")


def typed_columns(cols: dict) -> dict[str, np.ndarray]:
    out = {}
    steps = len(cols.get("step", []))
    for k in COLUMNS:
        if k not in cols and k in _NEWER_COLUMNS:
            out[k] = np.full(steps, np.nan)
            continue
        v = np.asarray(cols.get(k, []))
        if k in _INT_COLUMNS:
            out[k] = v.astype(np.int64)
        elif k in _BOOL_COLUMNS:
            out[k] = v.astype(bool)
        else:
            out[k] = v.astype(np.float64)
    return out


def load_record(path) -> Record:
    """Load a record saved by ``Record.save`` (JSON or NPZ)."""
    return Record.load(path)
