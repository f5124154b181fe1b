"""Rows and reports of :mod:`nmbake.validate`: :class:`Check`, :class:`Report`, the grading
rule shared by every check, and the heat map of per-texel failures.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

# Bits of the per-texel failure mask (:attr:`Report.failures`).
FAIL_Z = 1  # z <= 0 or below low_z
FAIL_LENGTH = 2  # |n| off 1 by more than the bound
FAIL_FACING = 4  # shaded normal faces into the surface (object space: away from the mesh's)
FAIL_SEAM = 8  # disagrees with the other side of a UV seam
FAIL_OVERLAP = 16  # covered by more than one UV triangle
FAIL_EMPTY = 32  # empty (alpha 0 or black) where a value is needed
FAIL_FRAME = 64  # on a triangle whose tangent frame is invalid or has the wrong handedness
FAIL_BITS = {
    "z": FAIL_Z, "length": FAIL_LENGTH, "facing": FAIL_FACING, "seam": FAIL_SEAM,
    "overlap": FAIL_OVERLAP, "empty": FAIL_EMPTY, "frame": FAIL_FRAME,
}

STATUSES = ("pass", "warn", "fail", "info")

DIAGNOSIS_ORDER = (
    "format", "texels", "mesh_uvs", "empty", "float_encoding", "decode", "channel_order",
    "tangent_space", "object_space", "green_convention", "compression", "compression_p99",
    "mips", "rounding", "unit_length", "negative_z", "low_z", "mesh_normals", "flat", "frames",
    "handedness", "facing", "seams", "uv_overlap", "mirrored",
)
"""Checks from the most specific cause to the most general symptom (for the diagnosis)."""


@dataclasses.dataclass
class Check:
    """One row of the report: what was measured, against what limit, and the verdict.

    ``limit`` is what the value was judged against: ``{"warn": w, "fail": f}`` for numbers
    (None where a limit does not apply), the expected value for categories (``"xyz"``).
    ``status`` is ``pass``, ``warn``, ``fail`` or ``info`` (reported, never judged).
    """

    name: str
    value: Any
    limit: Any
    status: str
    message: str = ""
    detail: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """Not failed (a warning passes)."""
        return self.status != "fail"

    @property
    def judged(self) -> bool:
        return self.status != "info"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "limit": self.limit,
                "status": self.status, "message": self.message,
                **({"detail": self.detail} if self.detail else {})}


@dataclasses.dataclass
class Report:
    """The result of :func:`validate_map`.

    Attributes
    ----------
    checks : list of Check
    failures : (H, W) uint8
        Per-texel failure bits (``FAIL_*``); 0 where a texel passed every per-texel check.
    covered : (H, W) bool or None
        With a mesh: texels inside a UV triangle (the rest is gutter).
    info : dict
        Size, depth, space, conventions expected and found.
    """

    checks: list[Check]
    failures: npt.NDArray[np.uint8]
    covered: npt.NDArray[np.bool_] | None = None
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[str]:
        """Names of the failed checks, in order."""
        return [c.name for c in self.checks if c.status == "fail"]

    @property
    def warned(self) -> list[str]:
        """Names of the checks that warned, in order."""
        return [c.name for c in self.checks if c.status == "warn"]

    @property
    def diagnosis(self) -> str | None:
        """The most specific failure, as one line (None when the map passed).

        A swapped or object-space map fails several checks; the cause is the most specific
        of them, in the order of :data:`DIAGNOSIS_ORDER`.
        """
        failed = {c.name: c for c in self.checks if c.status == "fail"}
        for name in DIAGNOSIS_ORDER:
            if name in failed:
                return f"{name}: {failed[name].message}"
        return None

    def check(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "failed": self.failed, "warned": self.warned,
                "diagnosis": self.diagnosis, **self.info,
                "checks": [c.to_dict() for c in self.checks]}


def _r(x: float, nd: int = 6) -> float:
    return float(round(float(x), nd))


def _share(mask: npt.NDArray[np.bool_], total: int) -> float:
    return _r(int(np.count_nonzero(mask)) / total) if total else 0.0


def grade(name: str, value: float, *, warn: float | None, fail: float | None, strict: bool,
          message: str, nd: int = 6, **detail: Any) -> Check:
    """A row for a value that is worse the larger it is.

    Above ``fail`` it fails; above ``warn`` it warns (fails with ``strict``). A ``warn``
    raised above ``fail`` raises ``fail`` with it.

    >>> grade("x", 0.02, warn=0.0, fail=0.01, strict=False, message="").status
    'fail'
    >>> grade("x", 0.005, warn=0.0, fail=0.01, strict=False, message="").status
    'warn'
    >>> grade("x", 0.005, warn=0.0, fail=0.01, strict=True, message="").status
    'fail'
    """
    if fail is not None and warn is not None:
        fail = max(fail, warn)
    if strict and warn is not None:
        fail = warn if fail is None else min(fail, warn)
    status = "pass"
    if fail is not None and value > fail:
        status = "fail"
    elif warn is not None and value > warn:
        status = "warn"
    return Check(name, _r(value, nd), {"warn": warn, "fail": fail}, status, message, detail)


def verdict(name: str, value: Any, expected: Any, ok: bool, message: str,
            **detail: Any) -> Check:
    """A row for a category that is either as expected (pass) or not (fail)."""
    return Check(name, value, expected, "pass" if ok else "fail", message, detail)


def info(name: str, value: Any, message: str, **detail: Any) -> Check:
    """A row reported without a verdict."""
    return Check(name, value, None, "info", message, detail)


HEAT_COLOURS = (
    (FAIL_EMPTY, (40, 80, 255)),
    (FAIL_OVERLAP, (0, 230, 230)),
    (FAIL_FRAME, (160, 0, 255)),
    (FAIL_LENGTH, (255, 150, 0)),
    (FAIL_SEAM, (255, 255, 0)),
    (FAIL_FACING, (255, 0, 255)),
    (FAIL_Z, (255, 0, 0)),
)
"""Heat-map colour of each failure bit; later entries are drawn over earlier ones."""


def heatmap(report: Report, pixels: npt.NDArray[Any] | None = None) -> npt.NDArray[np.uint8]:
    """An RGB picture of the per-texel failures.

    Passing texels show the map itself, darkened to a third (or mid-grey without it); the
    gutter is black; failing texels take the colour of :data:`HEAT_COLOURS`.
    """
    f = report.failures
    H, W = f.shape
    if pixels is not None and pixels.ndim == 3 and pixels.shape[2] >= 3:
        p = np.asarray(pixels)[..., :3]
        if np.issubdtype(p.dtype, np.integer):
            base = p.astype(np.float32) / np.iinfo(p.dtype).max
        else:
            base = np.clip(np.nan_to_num(p.astype(np.float32)), 0, 1)
        out = (base * 85).astype(np.uint8)
    else:
        out = np.full((H, W, 3), 85, np.uint8)
    if report.covered is not None:
        out[~report.covered] = 0
    for bit, colour in HEAT_COLOURS:
        out[(f & bit) != 0] = colour
    return out


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def summary_lines(report: dict[str, Any]) -> list[str]:
    """The readable table of a validate report, one line per check."""
    lines = []
    tags = {"pass": "ok  ", "warn": "WARN", "fail": "FAIL", "info": "--  "}
    for c in report["checks"]:
        lines.append(f"  {tags[c['status']]} {c['name']:<17} {_fmt(c['value']):>12}  "
                     f"(limit {_limit(c['limit'])})  {c['message']}")
    return lines


def _limit(limit: Any) -> str:
    if isinstance(limit, dict):
        parts = [f"{k} {_fmt(v)}" for k, v in limit.items() if v is not None]
        return ", ".join(parts) if parts else "-"
    return _fmt(limit)
