"""Atomic output files (temp file in the same folder + ``os.replace``): JSON, PNG, HTML, Markdown."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["json_safe", "read_yaml_mapping", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` so readers never see a half file; normal permissions (0666 & ~umask)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """UTF-8 text version of :func:`write_bytes_atomic`."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def json_safe(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to None (never NaN in JSON)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(float(value)) else None
    return value


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> Path:
    """Indented JSON (NaN/inf as null) written atomically."""
    return write_text_atomic(path, json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n")


def read_yaml_mapping(
    path: str | os.PathLike[str], what: str, error: type[Exception], expect: str = "", empty_ok: bool = True
) -> dict[str, Any]:
    """The top-level mapping of the YAML file ``path``; problems raise ``error`` naming ``what`` and the file.

    what: e.g. ``"rig file"``; expect: what the mapping should hold (for the message); empty_ok: an
    empty file is ``{}`` (else it is an error like any non-mapping).
    """
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as err:
        raise error(f"cannot read {what} {p}: {err.strerror or err}") from err
    except yaml.YAMLError as err:
        raise error(f"{what} {p} is not valid YAML: {err}") from err
    if data is None and empty_ok:
        return {}
    if not isinstance(data, dict):
        raise error(f"{what} {p} must hold a mapping{' ' + expect if expect else ''}, got {type(data).__name__}")
    return data
