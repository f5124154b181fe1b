"""Files an asset names beside itself (a glTF's buffers and images, an OBJ's material
libraries), found and read safely.

A pipeline reads files from strangers: a name may not lead outside the asset's folder (an
absolute path, a scheme or drive, ``..``, a link), nor name something that is not a regular
file (``/dev/zero``, a FIFO, a folder), and reading may not block or read without bound.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from nmbake.errors import InputError


def local_file(asset: Path, name: str, at: str, *, path: str | None = None,
               owner: str = "asset") -> Path:
    """The file that ``name`` names in the folder of ``asset``, resolved (it may not exist:
    what a missing file means is the caller's).

    ``path`` is the relative path ``name`` stands for (a glTF URI unquoted, an OBJ's
    backslashes made slashes; default ``name``); ``at`` starts every message (the asset, and
    where it names the file) and ``owner`` says what the asset is in them. Refused before
    anything is read: an absolute path, a scheme or drive (``file:``, ``C:``), a path that
    resolves (through ``..`` or links) outside the folder or cannot be resolved (a link
    loop), and a name of something that exists but is not a regular file.
    """
    rel = name if path is None else path
    shown = repr(name[:80])
    if ":" in rel.split("/", 1)[0] or rel.startswith(("/", "\\")) or "\0" in rel:
        raise InputError(f"{at} names {shown}, which is not a path relative to the {owner}; "
                         f"nmbake reads only files in the {owner}'s folder")
    folder = asset.parent.resolve()
    try:
        target = (asset.parent / rel).resolve()
        inside = target.is_relative_to(folder)
        odd = inside and target.exists() and not target.is_file()
    except (OSError, RuntimeError) as exc:  # a link loop, a name too long
        raise InputError(f"{at} names {shown}, which cannot be resolved "
                         f"({type(exc).__name__}); give the name of a file in the {owner}'s "
                         "folder") from None
    if not inside:
        raise InputError(f"{at} names {shown}, which leaves the {owner}'s folder {folder}; "
                         f"nmbake reads only files in that folder, move the file beside the "
                         f"{owner}")
    if odd:
        raise InputError(f"{at} names {target}, which is not a regular file; give the file "
                         "itself")
    return target


def read_local(target: Path, at: str, *, size: int | None = None,
               limit: int | None = None) -> bytes:
    """The bytes of ``target`` (from :func:`local_file`): opened without blocking (a FIFO put
    there after the check must not hang the read) and refused unless it is a regular file.

    ``size``: exactly that many bytes from its start, refused when the file holds fewer;
    else the whole file, refused when it holds more than ``limit`` bytes. A missing file
    raises FileNotFoundError (the caller names the fix).
    """
    fd = os.open(target, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{at} names {target}, which is not a regular file; give the "
                             "file itself")
        if size is not None and info.st_size < size:
            raise InputError(f"{at} claims {size} bytes, {target} holds {info.st_size}; the "
                             "file is truncated or the wrong one")
        if size is None and limit is not None and info.st_size > limit:
            raise InputError(f"{at} names {target}, which is {info.st_size} bytes, more than "
                             f"such a file holds (at most {limit}); fix the file")
        data = fh.read(info.st_size if size is None else size)
    if size is not None and len(data) != size:
        raise InputError(f"{at}: {target} ended after {len(data)} bytes while being read; it "
                         "changed, try again")
    return data
