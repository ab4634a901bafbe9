"""Lossless JSON: Python values written so that reading them back gives the same values,
floats bit for bit.

Python's :mod:`json` writes a finite float as its shortest round-tripping ``repr``, so a
finite float travels exactly; what JSON cannot say is tagged with a ``"$"`` key:

=============================  ==================================================================
value                          JSON
=============================  ==================================================================
None, bool, int, str           themselves
finite float                   a number (``-0.0`` stays ``-0.0``)
non-finite float               ``{"$float": "nan" | "inf" | "-inf"}`` (another NaN by its bits,
                               ``"nan:0x7ff8000000000001"``)
list                           an array of the items
dict of str keys               an object (a key starting with ``$`` makes it a ``$dict``)
other dict                     ``{"$dict": [[key, value], ...]}``
tuple                          ``{"$tuple": [...]}``
NumPy bool, int, float array   ``{"$array": nested lists, "dtype": "float64", "shape": [...]}``,
                               non-finite entries as the strings of ``$float``
NumPy scalar                   ``{"$scalar": value, "dtype": "float64"}``
an object a caller knows       ``{"$type": name, "data": ...}`` (its own writer's JSON)
=============================  ==================================================================

Anything else is refused (:class:`~trajopt.errors.TrajoptError`, naming where it is) rather
than written approximately.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from trajopt.errors import TrajoptError

__all__ = ["ObjectReader", "ObjectWriter", "decode", "encode"]

#: ``value -> (name, data)`` for an object the caller writes itself, or None if unknown.
ObjectWriter = Callable[[Any], "tuple[str, Any] | None"]
#: Readers of the objects by name: ``data -> object``.
ObjectReader = Mapping[str, Callable[[Any], Any]]

_NAN_BITS = struct.unpack("<Q", struct.pack("<d", math.nan))[0]


def _float_text(x: float) -> str:
    """The ``$float`` text of a non-finite float."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    bits = struct.unpack("<Q", struct.pack("<d", x))[0]
    return "nan" if bits == _NAN_BITS else f"nan:{bits:#018x}"


def _float_of(text: Any) -> float:
    if text in ("inf", "-inf", "nan"):
        return float(text)
    if isinstance(text, str) and text.startswith("nan:0x"):
        return struct.unpack("<d", struct.pack("<Q", int(text[4:], 16)))[0]
    raise TrajoptError(f"not a lossless float: {text!r}")


def _nonfinite_to_text(item: Any) -> Any:
    if isinstance(item, list):
        return [_nonfinite_to_text(i) for i in item]
    return item if math.isfinite(item) else _float_text(item)


def _text_to_float(item: Any) -> Any:
    if isinstance(item, list):
        return [_text_to_float(i) for i in item]
    return _float_of(item) if isinstance(item, str) else item


def encode(value: Any, objects: ObjectWriter | None = None, where: str = "value") -> Any:
    """``value`` as lossless JSON (see the module's table).

    Parameters
    ----------
    value
        What to write.
    objects
        Writes the objects the caller knows (``value -> (name, data)`` or None).
    where
        What ``value`` is, for the message of a refusal (``"stats"``).

    Raises
    ------
    TrajoptError
        For a value of no known kind, naming where it lies (``stats['x'][2]``).
    """
    if value is None or type(value) in (bool, int, str):
        return value
    if type(value) is float:
        return value if math.isfinite(value) else {"$float": _float_text(value)}
    if isinstance(value, np.ndarray):
        return _encode_array(value, where)
    if isinstance(value, np.generic) and value.dtype.kind in "biuf":
        return {"$scalar": encode(value.item(), objects, where), "dtype": value.dtype.str}
    known = None if objects is None else objects(value)
    if known is not None:
        name, data = known
        return {"$type": name, "data": data}
    if isinstance(value, list):
        return [encode(v, objects, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, tuple):
        return {"$tuple": [encode(v, objects, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, Mapping):
        items = [(k, encode(v, objects, f"{where}[{k!r}]")) for k, v in value.items()]
        if all(isinstance(k, str) and not k.startswith("$") for k, _ in items):
            return dict(items)
        return {"$dict": [[encode(k, objects, f"{where} key"), v] for k, v in items]}
    raise TrajoptError(f"cannot write {where} losslessly: a {type(value).__name__} ({value!r:.60})")


def _encode_array(a: np.ndarray, where: str) -> dict[str, Any]:
    if a.dtype.kind not in "biuf":
        raise TrajoptError(f"cannot write {where} losslessly: an array of dtype {a.dtype}")
    items = a.tolist()
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        items = _nonfinite_to_text(items)
    return {"$array": items, "dtype": a.dtype.str, "shape": list(a.shape)}


def decode(data: Any, objects: ObjectReader | None = None) -> Any:
    """The value :func:`encode` wrote (``objects`` reads the caller's objects by name).

    Raises
    ------
    TrajoptError
        For a tag it does not know (an object name ``objects`` lacks) or a malformed one.
    """
    if isinstance(data, list):
        return [decode(v, objects) for v in data]
    if not isinstance(data, dict):
        return data
    tags = [k for k in data if isinstance(k, str) and k.startswith("$")]
    if not tags:
        return {k: decode(v, objects) for k, v in data.items()}
    try:
        return _decode_tagged(tags[0], data, objects)
    except (KeyError, TypeError, ValueError) as exc:
        raise TrajoptError(f"malformed lossless JSON {tags[0]!r}: {exc}") from None


def _decode_tagged(tag: str, data: dict[str, Any], objects: ObjectReader | None) -> Any:
    if tag == "$float":
        return _float_of(data["$float"])
    if tag == "$tuple":
        return tuple(decode(v, objects) for v in data["$tuple"])
    if tag == "$dict":
        return {decode(k, objects): decode(v, objects) for k, v in data["$dict"]}
    if tag == "$array":
        dtype = np.dtype(data["dtype"])
        if dtype.kind not in "biuf":
            raise ValueError(f"dtype {dtype} is not a number type")
        items = _text_to_float(data["$array"]) if dtype.kind == "f" else data["$array"]
        return np.array(items, dtype=dtype).reshape(data["shape"])
    if tag == "$scalar":
        return np.dtype(data["dtype"]).type(decode(data["$scalar"], objects))
    if tag == "$type":
        name = data["$type"]
        if objects is None or name not in objects:
            known = ", ".join(sorted(objects or ())) or "none"
            raise TrajoptError(f"lossless JSON holds an object {name!r}; known: {known}")
        return objects[name](data["data"])
    raise TrajoptError(f"lossless JSON holds an unknown tag {tag!r}")
