"""Reading a glTF's files safely: GLB chunks, and buffers from data: URIs or files beside
the asset, every size and path checked before anything is read.

A pipeline reads files from strangers: a URI may not lead outside the asset's folder (an
absolute path, ``..``, a link), name something that is not a regular file (``/dev/zero``, a
FIFO, a folder), or claim more bytes than its file holds.
"""

from __future__ import annotations

import base64
import json
import os
import stat
import struct
from pathlib import Path
from typing import Any

from nmbake.errors import InputError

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


def local_file(p: Path, uri: Any, what: str) -> Path:
    """The file a relative ``uri`` of asset ``p`` names, refused (before anything is read)
    when it is absolute, has a scheme, or resolves (through ``..`` or links) outside the
    asset's folder: files from strangers may not make nmbake read elsewhere."""
    from urllib.parse import unquote

    if not isinstance(uri, str) or not uri:
        raise InputError(f"{p}: {what} has a uri that is not a string; the file is corrupt")
    rel = unquote(uri)
    scheme = rel.split("/", 1)[0]
    if ":" in scheme or rel.startswith(("/", "\\")) or "\0" in rel:
        raise InputError(f"{p}: {what} names {uri[:80]!r}, which is not a path relative to "
                         "the asset; nmbake reads only files in the asset's folder")
    folder = p.parent.resolve()
    target = (p.parent / rel).resolve()
    if not target.is_relative_to(folder):
        raise InputError(f"{p}: {what} names {uri[:80]!r}, which leaves the asset's folder "
                         f"{folder}; nmbake reads only files in that folder, move the file "
                         "beside the asset")
    if target.exists() and not target.is_file():
        raise InputError(f"{p}: {what} names {target}, which is not a regular file; give the "
                         "file itself")
    return target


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
    target = local_file(p, uri, what)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)  # a FIFO must not block the open
    try:
        fd = os.open(target, flags)
    except FileNotFoundError:
        raise InputError(f"{p}: {what} file {target} is missing; keep the .bin beside the "
                         ".gltf") from None
    with os.fdopen(fd, "rb") as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{p}: {what} names {target}, which is not a regular file; give "
                             "the file itself")
        if info.st_size < size:
            raise InputError(f"{p}: {what} claims {size} bytes, {target} holds "
                             f"{info.st_size}; the file is truncated or the wrong one")
        data = fh.read(size)
    if len(data) != size:
        raise InputError(f"{p}: {what}: {target} ended after {len(data)} bytes while being "
                         "read; it changed, try again")
    return data


def non_negative(value: Any, what: str, p: Path) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise InputError(f"{p}: {what} is {value!r}, not a non-negative integer; the file is "
                         "corrupt")
    return value
