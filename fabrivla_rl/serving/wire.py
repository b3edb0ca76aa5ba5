"""openpi's wire format: msgpack, with numpy arrays and scalars as tagged maps.

The same bytes ``openpi_client.msgpack_numpy`` writes and reads, so its
``WebsocketClientPolicy`` talks to ``fabrivla-rl serve`` unchanged (its package pins
``numpy<2`` and cannot be a dependency here; ``tests/serving`` checks the two agree).
Object, void and complex arrays are refused: they have no portable encoding.
"""

from __future__ import annotations

import msgpack
import numpy as np


def _encode(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"arrays of dtype {obj.dtype} cannot be sent")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _decode(obj: dict):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj) -> bytes:
    """Encode a (nested) dict of numbers, strings and numpy arrays."""
    return msgpack.packb(obj, default=_encode)


def unpackb(data: bytes):
    """Decode what :func:`packb` (or openpi's packer) wrote; arrays are read-only views."""
    return msgpack.unpackb(data, object_hook=_decode)
