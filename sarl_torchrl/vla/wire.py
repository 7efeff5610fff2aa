"""The openpi policy-server wire format: msgpack maps whose numpy arrays travel as
``{"__ndarray__": True, "data": <bytes>, "dtype": <numpy typestr>, "shape": [...]}`` (and numpy
scalars as ``{"__npgeneric__": True, "data": <item>, "dtype": ...}``).

Written here (from the format openpi documents in its client) rather than imported from
``openpi-client``, because ``openpi-client`` 0.1.2 pins ``numpy<2`` and this project runs
numpy 2; the format is a dozen lines on top of ``msgpack``. Object, void and complex dtypes are
refused both ways: an object array's bytes would be read as Python pointers.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

_REFUSED_KINDS = ("V", "O", "c")


class WireError(ValueError):
    """A message that is not valid openpi msgpack-numpy."""


def _encode(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in _REFUSED_KINDS:
        raise WireError(f"arrays of dtype {obj.dtype} cannot be sent")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": list(obj.shape),
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__} over the openpi protocol")


def _decode(obj: dict):
    if b"__ndarray__" not in obj and b"__npgeneric__" not in obj:
        return obj
    dtype = np.dtype(obj[b"dtype"])
    if dtype.hasobject or dtype.kind in _REFUSED_KINDS:
        raise WireError(f"refusing an array of dtype {dtype}")
    if b"__npgeneric__" in obj:
        return dtype.type(obj[b"data"])
    shape = tuple(int(s) for s in obj[b"shape"])
    data = obj[b"data"]
    if len(data) != int(np.prod(shape, dtype=np.int64)) * dtype.itemsize:
        raise WireError(f"array of shape {shape} and dtype {dtype} with {len(data)} bytes")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def packb(message: Any) -> bytes:
    """One message (dicts, lists, str, numbers, numpy arrays) as a binary frame."""
    return msgpack.packb(message, default=_encode, use_bin_type=True)


def unpackb(frame: bytes) -> Any:
    """A binary frame back to the message (arrays as writable numpy arrays)."""
    try:
        return msgpack.unpackb(frame, object_hook=_decode, raw=False, strict_map_key=False)
    except WireError:
        raise
    except (ValueError, TypeError, KeyError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as err:
        raise WireError(f"not an openpi msgpack message: {err}") from err
