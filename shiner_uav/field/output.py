"""Plain JSON out of the field test's results: numpy unwrapped, NaN as null."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import msgspec
import numpy as np


def ids_text(ids: list[int]) -> str:
    """'1, 2, 3' (the first ten, then how many more)."""
    shown = ", ".join(str(i) for i in ids[:10])
    return shown + (f" and {len(ids) - 10} more" if len(ids) > 10 else "")


def jsonable(obj: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays unwrapped, NaN and infinities as null."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, msgspec.Struct):
        return jsonable(msgspec.to_builtins(obj))
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return jsonable(dataclasses.asdict(obj))
    if isinstance(obj, (set, frozenset)):
        return jsonable(sorted(obj))
    return obj


def write_json(path: Path, obj: Any) -> None:
    """Write obj as indented JSON (see jsonable)."""
    path.write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")
