"""The one decoding boundary for JSON and TOML text, on the wire and in files.

Everything auv-excite reads from outside — a Zenoh payload, a profile, a vehicle file, a
measurement file — is parsed here, and nothing a document contains can raise past it
except :class:`DocumentError` (an :class:`~auv_excite.core.errors.AuvExciteError`, so every
command exits 2 with one line). The rules, the same for every document:

- at most ``max_bytes`` of UTF-8 text;
- JSON without NaN or Infinity (they are not JSON); TOML as ``tomllib`` reads it;
- containers nested at most :data:`MAX_DEPTH` deep (``[[[[…]]]]`` 100 000 deep is a
  ``depth`` refusal, not a ``RecursionError``);
- integers within the signed 64-bit range (a 400-digit integer would overflow
  ``float()`` later, and very long digit strings cost quadratic time to convert);
- floats finite (``1e400`` reads as ``inf`` and is refused);
- any other failure of the parser (``MemoryError`` aside) becomes a refusal too.

``python -c "from auv_excite.core.documents import loads_json; loads_json('[' * 10**5, what='x')"``
prints ``DocumentError: x: nested deeper than 64 levels (depth)``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

from auv_excite.core.errors import AuvExciteError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = [
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "INT_RANGE",
    "DocumentError",
    "excerpt",
    "is_number",
    "loads_json",
    "lookup",
    "loads_toml",
    "read_json_file",
    "read_text_file",
    "read_toml_file",
]

#: Deepest nesting of arrays and objects (tables) accepted [levels]. Every document of the
#: contract and every file format here is at most 5 deep.
MAX_DEPTH = 64

#: Largest file read [bytes]: a 10-minute, 5-channel, 100 Hz profile is about 6 MB.
MAX_FILE_BYTES = 256 * 2**20

#: Integers accepted, inclusive: the signed 64-bit range.
INT_RANGE = (-(2**63), 2**63 - 1)


class DocumentError(AuvExciteError):
    """A document that cannot be read: ``kind`` says which rule it broke.

    Attributes
    ----------
    kind : str
        ``"size"``, ``"utf8"``, ``"json"``, ``"toml"``, ``"depth"``, ``"number"`` or
        ``"io"``.
    """

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def excerpt(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for a message that shows a value
    read from a document (which may be a string of a million characters)."""
    if isinstance(value, str) and len(value) > limit:
        value = value[: limit + 1]  # not the whole string's repr
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def is_number(value: Any) -> bool:
    """Whether a document value is a number: an int or a float, not a boolean."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def lookup(doc: Any, *keys: str, default: Any = None) -> Any:
    """``doc[k1][k2]…``, or ``default`` where a key is missing or a level is not an object
    (free-form metadata such as a profile's ``design`` block may hold anything)."""
    for key in keys:
        if not isinstance(doc, dict) or key not in doc:
            return default
        doc = doc[key]
    return doc


def _int_parser(bits: int):
    lo, hi = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    max_digits = len(str(hi))

    def parse(text: str) -> int:
        digits = len(text) - (text[0] in "+-")
        if digits > max_digits:  # refuse before converting a long digit string
            raise _NumberError(f"integer of {digits} digits")
        value = int(text)
        if not lo <= value <= hi:
            raise _NumberError(f"integer {text}")
        return value

    return parse


_parse_int = _int_parser(64)


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _NumberError(f"number {text[:40]}{'…' if len(text) > 40 else ''}")
    return value


def _parse_constant(name: str) -> Any:
    raise _ConstantError(f"{name} is not JSON")


class _NumberError(ValueError):
    pass


class _ConstantError(ValueError):
    pass


_NUMBER_RULE = (
    "integers must lie within ±2^63 and numbers be finite (write a large value as a float, "
    "1e30; NaN and Infinity are not JSON)"
)


def _check_depth(doc: Any, what: str, max_depth: int, check_ints: bool = True) -> None:
    """Walk ``doc`` without recursion: refuse nesting deeper than ``max_depth`` and, for
    TOML (whose parser has no number hooks for integers), out-of-range numbers."""
    stack = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            children = node.values()
        elif isinstance(node, list):
            children = node
        else:
            if isinstance(node, bool):
                continue
            if check_ints and isinstance(node, int) and not INT_RANGE[0] <= node <= INT_RANGE[1]:
                raise DocumentError(
                    "number", f"{what}: integer of {len(str(abs(node)))} digits; {_NUMBER_RULE}"
                )
            if isinstance(node, float) and not math.isfinite(node):
                raise DocumentError("number", f"{what}: number {node}; {_NUMBER_RULE}")
            continue
        if depth > max_depth:
            raise DocumentError("depth", f"{what}: nested deeper than {max_depth} levels")
        stack.extend((c, depth + 1) for c in children)


def _text(data: bytes | bytearray | memoryview | str, what: str, max_bytes: int) -> str:
    if len(data) > max_bytes:
        raise DocumentError("size", f"{what}: {len(data)} bytes exceeds the limit of {max_bytes}")
    if isinstance(data, str):
        return data
    try:
        return bytes(data).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DocumentError(
            "utf8", f"{what}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None


def loads_json(
    data: bytes | bytearray | memoryview | str,
    *,
    what: str,
    max_bytes: int = MAX_FILE_BYTES,
    max_depth: int = MAX_DEPTH,
    int_bits: int = 64,
) -> Any:
    """Parse JSON text under the rules of this module.

    Parameters
    ----------
    data : bytes or str
        The document (bytes are decoded as UTF-8).
    what : str
        What the document is, for the message (``"profile 'p.json'"``, ``"cmd"``).
    max_bytes : int
        Largest document [bytes].
    max_depth : int
        Deepest nesting [levels].
    int_bits : int
        Integers accepted are those of a signed integer of this many bits [-]: 64 for
        every document a user or a peer writes; a format that stores wider integers (the
        128-bit random state of an older PSO checkpoint) names its own.

    Raises
    ------
    DocumentError
        Whatever is wrong with the document; nothing else.
    """
    text = _text(data, what, max_bytes)
    parse_int = _parse_int if int_bits == 64 else _int_parser(int_bits)
    doc = _parse(
        lambda: json.loads(
            text, parse_int=parse_int, parse_float=_parse_float, parse_constant=_parse_constant
        ),
        what, max_depth, "json", "JSON",
    )  # fmt: skip
    _check_depth(doc, what, max_depth, check_ints=False)  # parse_int checked them
    return doc


def _parse(parse, what: str, max_depth: int, kind: str, language: str) -> Any:
    """Run ``parse()`` and turn whatever it raises into a :class:`DocumentError`."""
    try:
        return parse()
    except _NumberError as exc:
        raise DocumentError("number", f"{what}: {exc}; {_NUMBER_RULE}") from None
    except _ConstantError as exc:
        raise DocumentError(kind, f"{what}: not valid {language}: {exc}") from None
    except RecursionError:
        raise DocumentError("depth", f"{what}: nested deeper than {max_depth} levels") from None
    except MemoryError:
        raise
    except Exception as exc:  # the parser's own error, and anything else it may raise
        raise DocumentError(kind, f"{what}: not valid {language}: {str(exc)[:300]}") from None


def loads_toml(
    data: bytes | str, *, what: str, max_bytes: int = MAX_FILE_BYTES, max_depth: int = MAX_DEPTH
) -> dict:
    """Parse TOML text under the rules of this module (see :func:`loads_json`)."""
    text = _text(data, what, max_bytes)
    doc = _parse(lambda: tomllib.loads(text, parse_float=_parse_float), what, max_depth,
                 "toml", "TOML")  # fmt: skip
    _check_depth(doc, what, max_depth)
    return doc


def _read(path: str | Path, what: str, max_bytes: int) -> bytes:
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise DocumentError("size", f"{what}: {size} bytes exceeds the limit of {max_bytes}")
        with path.open("rb") as f:
            return f.read(max_bytes + 1)
    except OSError as exc:
        raise DocumentError("io", f"{what} cannot be read: {exc}") from None


def read_text_file(path: str | Path, *, what: str, max_bytes: int = MAX_FILE_BYTES) -> str:
    """Read a UTF-8 text file under the size rule of this module (for formats parsed
    elsewhere, such as CSV)."""
    return _text(_read(path, what, max_bytes), what, max_bytes)


def read_json_file(path: str | Path, *, what: str, max_bytes: int = MAX_FILE_BYTES) -> Any:
    """Read and parse a JSON file (see :func:`loads_json`)."""
    return loads_json(_read(path, what, max_bytes), what=what, max_bytes=max_bytes)


def read_toml_file(path: str | Path, *, what: str, max_bytes: int = MAX_FILE_BYTES) -> dict:
    """Read and parse a TOML file (see :func:`loads_json`)."""
    return loads_toml(_read(path, what, max_bytes), what=what, max_bytes=max_bytes)
