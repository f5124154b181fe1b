"""Reading a glTF's files safely: GLB chunks, and buffers from data: URIs or files beside
the asset, every size and path checked before anything is read.

A pipeline reads files from strangers: a URI may not lead outside the asset's folder, name
something that is not a regular file (:mod:`nmbake.io.local_files` has those rules, shared
with OBJ's material libraries), or claim more bytes than its file holds.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from typing import Any

from nmbake.errors import InputError
from nmbake.io.local_files import local_file, read_local

GLB_MAGIC = 0x46546C67
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942


def glb_chunks(p: Path, data: bytes) -> tuple[Any, bytes | memoryview]:
    """The JSON document and the BIN chunk (a view, not a copy) of GLB ``data``."""
    if len(data) < 20:
        raise InputError(f"{p}: too short for a GLB file; the file is truncated")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC:
        raise InputError(f"{p}: not a GLB file (bad magic); check the file")
    if version != 2:
        raise InputError(f"{p}: glTF version {version}; nmbake reads glTF 2.0")
    if length != len(data):
        raise InputError(f"{p}: the GLB header says {length} bytes, the file has {len(data)}; "
                         "the file is truncated or has data appended")
    off = 12
    doc = None
    bin_chunk: bytes | memoryview = b""
    view = memoryview(data)
    while off + 8 <= length:
        clen, ctype = struct.unpack_from("<II", data, off)
        if off + 8 + clen > length:
            raise InputError(f"{p}: GLB chunk at byte {off} runs past the end; the file is "
                             "truncated")
        chunk = view[off + 8:off + 8 + clen]
        if ctype == CHUNK_JSON and doc is None:
            doc = json.loads(bytes(chunk).decode("utf-8"))
        elif ctype == CHUNK_BIN and not bin_chunk:
            bin_chunk = chunk
        off += 8 + clen
    if off != length:
        raise InputError(f"{p}: {length - off} stray bytes at the end of the GLB chunks; the "
                         "file is truncated or corrupt")
    if doc is None:
        raise InputError(f"{p}: GLB file without a JSON chunk; the file is corrupt")
    return doc, bin_chunk


def uri_file(p: Path, uri: Any, what: str) -> Path:
    """The file a relative ``uri`` of asset ``p`` names (percent-escapes decoded), checked by
    :func:`nmbake.io.local_files.local_file` before anything is read."""
    from urllib.parse import unquote

    if not isinstance(uri, str) or not uri:
        raise InputError(f"{p}: {what} has a uri that is not a string; the file is corrupt")
    return local_file(p, uri, f"{p}: {what}", path=unquote(uri))


def read_buffer(p: Path, index: int, buf: Any, bin_chunk: bytes | memoryview | None
                 ) -> bytes | memoryview:
    """Buffer ``index``: the GLB chunk, a data: URI or a file beside the asset, checked
    against its byteLength before it is read."""
    what = f"buffer {index}"
    size = buf.get("byteLength")
    if not isinstance(size, int) or isinstance(size, bool) or size < 0:
        raise InputError(f"{p}: {what} has no valid byteLength; the file is corrupt")
    uri = buf.get("uri")
    if uri is None:
        if bin_chunk is None or index != 0:
            raise InputError(f"{p}: {what} has no uri and is not a GLB's binary chunk; the "
                             "file is corrupt")
        if size > len(bin_chunk):
            raise InputError(f"{p}: {what} claims {size} bytes, the GLB's binary chunk holds "
                             f"{len(bin_chunk)}; the file is truncated or corrupt")
        return bin_chunk
    if isinstance(uri, str) and uri.startswith("data:"):
        head, sep, payload = uri.partition(",")
        if not sep or not head.endswith(";base64"):
            raise InputError(f"{p}: {what} is a data: URI without base64 data; re-export it")
        decoded = len(payload) // 4 * 3 - payload[-2:].count("=") if payload else 0
        if len(payload) % 4 or decoded != size:
            raise InputError(f"{p}: {what} holds {decoded} bytes in its data: URI but claims "
                             f"byteLength {size}; the file is corrupt")
        return base64.b64decode(payload, validate=True)
    target = uri_file(p, uri, what)
    try:
        return read_local(target, f"{p}: {what}", size=size)
    except FileNotFoundError:
        raise InputError(f"{p}: {what} file {target} is missing; keep the .bin beside the "
                         ".gltf") from None


def non_negative(value: Any, what: str, p: Path) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise InputError(f"{p}: {what} is {value!r}, not a non-negative integer; the file is "
                         "corrupt")
    return value
