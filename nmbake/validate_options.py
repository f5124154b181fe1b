"""The options of every validate check and the decoded map the checks take.

Kept apart from :mod:`nmbake.validate` so that the check modules (:mod:`nmbake.validate_mesh`,
:mod:`nmbake.validate_seams`) import them without importing the module that runs them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.encoding import quantisation_bound
from nmbake.validate_report import Check
from nmbake.validate_stats import median, percentile

SPACES = ("tangent", "object")


@dataclasses.dataclass(frozen=True)
class ValidateOptions:
    """Limits of every check, each default defined here once (docs/validate.md).

    ``max_*`` (and ``length_tolerance``, ``max_truncation``) are the strict limits: above them
    a check warns, or fails with ``strict``. ``fail_*`` are the limits above which a check
    fails in any mode (None: it never fails unless ``strict``). A ``max_*`` raised above its
    ``fail_*`` raises the fail limit with it.

    Attributes
    ----------
    convention : str or None
        The convention the map should be in: ``opengl`` or ``directx`` (None: ``opengl``).
    signed : bool
        Float maps: expect raw -1..1 instead of the 0..1 encoding.
    space : str
        ``tangent`` (default) or ``object``: which checks apply.
    strict : bool
        Fail on every warning (fresh exports).
    max_decode, fail_decode : float
        Median ``| |n| - 1 |``: a wrong decode (sRGB, another encoding) is off by 0.2-0.3.
    length_tolerance : float
        The 99th percentile of ``| |n| - 1 |`` may be this many quantisation bounds.
    max_truncation : float
        Truncation score (0 rounded, about 1 truncated).
    max_negative_z, fail_negative_z : float
        Share of texels with ``z <= 0``.
    low_z, max_low_z, fail_low_z : float
        Share of texels with ``z < low_z`` (tilted more than about 87 degrees).
    min_convention_confidence : float
        The green-channel test must be at least this sure before it fails a map.
    min_mean_z : float
        Smallest mean ``z`` of a tangent-space map (object-space maps average near 0).
    max_empty : float
        Share of empty texels (alpha 0 or black; of the covered texels with a mesh): fails.
    max_flat : float or None
        Share of flat texels; None reports it only (a flat map is a valid map).
    max_overlap, fail_overlap : float
        Share of covered texels inside more than one UV triangle (stacked UVs are legitimate).
    max_backfacing, fail_backfacing : float
        Share of covered texels whose shaded normal faces into the surface.
    max_seam_deg, fail_seam_deg : float
        Seam score, degrees (0..180): the mean angle between the two sides of smooth UV
        seams (:mod:`nmbake.validate_seams`).
    seam_inset : float
        How far inside each side of a seam (in texels) the seam is sampled.
    max_invalid_frames, fail_invalid_frames : float
        Share of vertices with invalid frames (non-unit or non-orthogonal T, bad w).
    max_wrong_handedness, fail_wrong_handedness : float
        Share of UV triangles whose ``w`` disagrees with the winding of their UVs.
    max_mirrored : float or None
        Share of covered texels on mirrored charts; None only counts them.
    max_mesh_disagree, fail_mesh_disagree : float
        Object space with a mesh: share of covered texels more than 90 degrees from the
        mesh's own normal.
    max_compression_deg, fail_compression_deg : float
        Textures (.dds, .ktx2) against their source map: mean angle (degrees) between level 0
        as decoded and the source. BC5 costs 0.03-0.8 on 2K maps, 1.5 on busy small ones; a
        different map tens of degrees (docs/validate.md).
    max_compression_p99_deg, fail_compression_p99_deg : float
        The same angle's 99th percentile (busy maps in BC5: about 2.5).
    max_mip_deg, fail_mip_deg : float
        Textures: the worst mip level's mean angle (degrees) to the renormalised average of
        the source (or of level 0). Middle levels are busy: BC5 reaches 2.5 there, bc3n 3.8
        (issue 14's 1-degree target holds on smooth 2K maps only). Which rule the chain
        follows is tested apart (:mod:`nmbake.validate_texture`).
    """

    convention: str | None = None
    signed: bool = False
    space: str = "tangent"
    strict: bool = False
    max_decode: float = 0.02
    fail_decode: float = 0.1
    length_tolerance: float = 1.0
    max_truncation: float = 0.5
    max_negative_z: float = 0.0
    fail_negative_z: float = 0.01
    low_z: float = 0.05
    max_low_z: float = 0.01
    fail_low_z: float | None = None
    min_convention_confidence: float = 0.8
    min_mean_z: float = 0.5
    max_empty: float = 0.5
    max_flat: float | None = None
    max_overlap: float = 0.0
    fail_overlap: float | None = None
    max_backfacing: float = 0.0
    fail_backfacing: float = 0.01
    max_seam_deg: float = 5.0
    fail_seam_deg: float = 20.0
    seam_inset: float = 0.75
    max_invalid_frames: float = 0.0
    fail_invalid_frames: float = 0.01
    max_wrong_handedness: float = 0.0
    fail_wrong_handedness: float = 0.01
    max_mirrored: float | None = None
    max_mesh_disagree: float = 0.0
    fail_mesh_disagree: float = 0.05
    max_compression_deg: float = 2.0
    fail_compression_deg: float = 5.0
    max_compression_p99_deg: float = 5.0
    fail_compression_p99_deg: float = 15.0
    max_mip_deg: float = 3.0
    fail_mip_deg: float = 10.0


def length_bound(bits: int, is_float: bool = False) -> float:
    """The largest ``| |n| - 1 |`` that storing a unit vector at this depth can cause.

    8 and 16 bit: :func:`~nmbake.encoding.quantisation_bound`. Half floats (16-bit float):
    sqrt(3) times the spacing of halfs in 0.5..1 (2**-11) in -1..1 units. Float: a few ulps.

    >>> round(length_bound(8), 4), round(length_bound(16, is_float=True), 5)
    (0.0068, 0.00085)
    """
    if is_float and bits == 16:
        return float(math.sqrt(3.0) * 2.0**-11)
    if is_float or bits >= 32:
        return 4e-6
    return quantisation_bound(bits)


@dataclasses.dataclass
class MapData:
    """A map decoded once for every check: what the check functions take.

    ``v`` holds the decoded vectors of the ``valid`` texels (inside the mesh's UV triangles
    when there is a mesh, and not empty), ``length`` their lengths and ``dev`` ``| |n| - 1 |``.
    Checks mark texels in ``failures`` through :meth:`mark`.
    """

    rgb: npt.NDArray[Any]
    n: npt.NDArray[np.float32]
    bits: int
    is_float: bool
    convention: str
    empty: npt.NDArray[np.bool_]
    region: npt.NDArray[np.bool_]
    valid: npt.NDArray[np.bool_]
    failures: npt.NDArray[np.uint8]
    raster: Any = None
    convention_found: dict[str, Any] | None = None  # the curl test's answer, once computed

    @functools.cached_property
    def all_valid(self) -> bool:
        return bool(self.valid.all())

    @functools.cached_property
    def index(self) -> npt.NDArray[np.intp]:
        """Flat indices of the valid texels, ascending: the order of :attr:`v`."""
        return np.flatnonzero(self.valid)

    def _valid_rows(self, a: npt.NDArray[Any]) -> npt.NDArray[Any]:
        """``a[self.valid]`` of an (H, W, 3) array, the same array: every texel valid (no
        mesh, nothing empty), a view; else taken by :attr:`index` where rows and columns
        merge without a copy, about twice as fast as numpy's boolean 2-D mask on 3-D."""
        if self.all_valid:
            return a.reshape(-1, 3)
        if a.strides[0] != a.shape[1] * a.strides[1]:
            return a[self.valid]
        return np.take(a.reshape(-1, 3), self.index, axis=0)

    @functools.cached_property
    def v(self) -> npt.NDArray[np.float32]:
        return self._valid_rows(self.n)

    @functools.cached_property
    def codes(self) -> npt.NDArray[Any]:
        """The stored RGB of the valid texels, (count, 3), in the order of :attr:`v`."""
        return self._valid_rows(self.rgb)

    @functools.cached_property
    def length(self) -> npt.NDArray[np.float32]:
        sq = np.einsum("ij,ij->i", self.v, self.v)
        return np.sqrt(sq, out=sq)

    @functools.cached_property
    def dev(self) -> npt.NDArray[np.float32]:
        d = self.length - np.float32(1.0)
        return np.abs(d, out=d)

    @functools.cached_property
    def median_dev(self) -> float:
        return median(self.dev)

    @functools.cached_property
    def p99_dev(self) -> float:
        return percentile(self.dev, 99)

    @functools.cached_property
    def means(self) -> list[float]:
        return [float(self.v[:, k].mean()) for k in range(3)]

    @property
    def count(self) -> int:
        return len(self.v)

    def mark(self, bad: npt.NDArray[np.bool_], bit: int) -> None:
        """Set ``bit`` on the valid texels where ``bad`` (over :attr:`v`) is True."""
        flat = self.failures.reshape(-1)
        if self.all_valid:
            np.bitwise_or(flat, np.uint8(bit), out=flat, where=bad)
        else:
            flat[self.index[bad]] |= bit


MapCheck = Callable[[MapData, ValidateOptions], Check]
