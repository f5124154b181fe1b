"""Incremental runs: the hash of a job's words, recorded beside each of its outputs.

After a job succeeds, the batch records a hash of its words beside each output, in one small
state file per output folder (:data:`STATE_NAME`). A job is skipped when all its outputs
exist, are at least as new as all its inputs, and carry the same hash.
"""

from __future__ import annotations

import contextlib
import glob as globmod
import json
import os
import shlex
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from nmbake import __version__
from nmbake.batch.manifest import Job
from nmbake.errors import NmbakeError

STATE_NAME = ".nmbake-batch.json"
"""The state file a batch keeps in every folder it writes outputs to."""


class State:
    """The hashes recorded beside outputs, one :data:`STATE_NAME` file per output folder.

    Only the supervisor (the process that runs the batch) reads and writes these files; each
    write replaces the file atomically.
    """

    def __init__(self) -> None:
        self._folders: dict[str, dict[str, Any]] = {}
        self._dirty: set[str] = set()
        self.error: str | None = None  # the first state file that could not be written

    def _folder(self, folder: str) -> dict[str, Any]:
        if folder not in self._folders:
            data: dict[str, Any] = {}
            with contextlib.suppress(OSError, ValueError):
                loaded = json.loads(Path(folder, STATE_NAME).read_text(encoding="utf-8"))
                if isinstance(loaded, dict) and isinstance(loaded.get("outputs"), dict):
                    data = loaded["outputs"]
            self._folders[folder] = data
        return self._folders[folder]

    def key(self, output: str) -> str | None:
        folder, name = os.path.split(output)
        entry = self._folder(folder).get(name)
        return entry.get("key") if isinstance(entry, dict) else None

    def is_current(self, job: Job) -> bool:
        """True when ``job`` may be skipped (see the module's notes)."""
        if not job.outputs:
            return False
        try:
            newest_input = max((os.stat(p).st_mtime_ns for p in job.inputs), default=0)
            oldest_output = min(os.stat(p).st_mtime_ns for p in job.outputs)
        except OSError:
            return False
        if oldest_output < newest_input:
            return False
        return all(self.key(p) == job.key for p in job.outputs)

    def forget(self, job: Job) -> None:
        for output in job.outputs:
            folder, name = os.path.split(output)
            if self._folder(folder).pop(name, None) is not None:
                self._dirty.add(folder)

    def record(self, job: Job) -> None:
        for output in job.outputs:
            folder, name = os.path.split(output)
            self._folder(folder)[name] = {"key": job.key, "chain": shlex.join(job.words)}
            self._dirty.add(folder)

    def flush(self) -> None:
        """Write every changed folder's state file; a folder that cannot be written keeps its
        old file (so its jobs run again next time) and the first failure is kept in
        :attr:`error` for the summary, one line."""
        from nmbake.io.files import atomic_output

        for folder in sorted(self._dirty):
            if not os.path.isdir(folder):
                self._dirty.discard(folder)
                continue
            text = json.dumps({"nmbake": __version__, "outputs": self._folders[folder]},
                              indent=1, sort_keys=True)
            try:
                with atomic_output(Path(folder, STATE_NAME)) as tmp:
                    tmp.write_text(text, encoding="utf-8")
            except NmbakeError as exc:
                self.error = self.error or f"batch state: {exc}"
                continue
            self._dirty.discard(folder)


def remove_temporaries(outputs: Iterable[str]) -> int:
    """Delete the temporary files a killed job may have left beside its outputs.

    They are named as :func:`nmbake.io.files.atomic_output` names them:
    ``.STEM.XXXXXXXX.tmpSUFFIX`` in the output's folder, a folder holding the file (eight
    characters from :func:`tempfile.mkdtemp`: ``*`` would also match a running job's
    ``.STEM.x.XXXXXXXX...``, the temporary of an output named ``STEM.x`` + SUFFIX); a plain
    file of that name is removed too.
    """
    from nmbake.io.files import discard_folder

    removed = 0
    for output in outputs:
        p = Path(output)
        if not p.parent.is_dir():
            continue
        pattern = f".{globmod.escape(p.stem)}.{'?' * 8}.tmp{globmod.escape(p.suffix)}"
        for tmp in p.parent.glob(pattern):
            if tmp.is_dir() and not tmp.is_symlink():
                discard_folder(tmp)
                removed += not tmp.exists()
                continue
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed += 1
    return removed
