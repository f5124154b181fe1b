"""Height map -> gradients -> tangent-space normals: options resolved into a plan, then run.

The normal of the height field ``z = S h`` in the opengl convention is
``n ~ (-S dh/dcol, +S dh/drow, 1)`` (docs/design.md; rows run down, green points up).
:func:`plan_normals` resolves the options (filter, strength, edges, convention, depth, signs
and code scale; every ``--compat`` rule through :func:`compat_profile`), and
:func:`run_plan` runs it through the fused strip encoder of :mod:`nmbake.heightmap_strips`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from nmbake.derivatives import FILTERS, KERNELS, Kernel, gaussian_derivative
from nmbake.encoding import CONVENTIONS, DEFAULT_CONVENTION, dtype_for_bits, first_nonfinite
from nmbake.errors import InputError, OptionError
from nmbake.heightmap_strips import StripPlan, run_strips
from nmbake.heightmap_strips import written_tilt as written_tilt  # re-exported for callers

if TYPE_CHECKING:
    from nmbake.compat import CompatProfile

EDGES = ("clamp", "wrap", "mirror")
CHANNELS = ("auto", "r", "g", "b", "a", "luma")
# Rec. 709 luma: heights are data, not colour, but an RGB height map is most often a grey image
# saved as RGB, for which any weights summing to 1 agree; 709 is the common modern choice.
LUMA_709 = (0.2126, 0.7152, 0.0722, 0.0)


@dataclasses.dataclass(frozen=True)
class NormalOptions:
    """Options of :func:`height_to_normal`; each default is defined here, once.

    Attributes
    ----------
    filter : str
        One of :data:`nmbake.derivatives.FILTERS`. ``auto`` (default) picks by input depth and
        edges, see :func:`choose_filter`.
    strength : float
        ``S`` of the conventions: slope per unit of normalised height per texel. 1 by default, the
        neutral value: the map shows the height field's own slopes.
    height_range, texture_size : float or None
        Physical units: a height range ``H`` and texture width ``L`` in world units give
        ``S = H * W / L``, the same slopes at any resolution. Both or neither.
    edges : str or None
        ``clamp`` (assumes nothing about what lies beyond the border), ``wrap`` (tileable
        maps; their normal maps tile exactly) or ``mirror`` (reflect about the border texel).
        None (default): ``clamp``, or the ``compat`` tool's own rule.
    convention : str or None
        ``opengl`` (glTF, Blender, Unity, Godot) or ``directx`` (green flipped). None
        (default): ``opengl``, or the ``compat`` tool's own convention.
    flip_x : bool
        Negate red (for tangent frames whose ``T`` points to decreasing u).
    invert : bool
        Use ``1 - h`` (dark is high).
    min_z : float
        Clamp tilt so that ``n.z >= min_z`` (0: no clamp, every tilt kept).
    scales : tuple of (sigma, weight)
        Multi-scale detail: derivative-of-Gaussian bands, each unit gain, combined with weights
        normalised to sum 1 (so strength is unchanged). Empty (default): one filter.
    bits : int or None
        Output depth 8, 16 or 32 (float). None: 8 for 8-bit input, else 16, so the output holds
        what the input can.
    signed : bool
        Float output only: raw -1..1 instead of the 0..1 encoding.
    dither : bool
        Integer output: random rounding offsets (deterministic, seeded by ``seed``), which trade
        8-bit banding for fine noise.
    seed : int
        Seed of the dither noise.
    compat : str or None
        ``gimp`` or ``nvtt``: reproduce that tool's kernels, gains, signs and rounding.
    threads : int or None
        Worker threads (None: all cores).
    strip_rows, tile_cols : int
        Tile size. Strips of 32 full rows (tile_cols 0) measured fastest on 8K maps: narrower
        tiles fit L2 better but lose more to GIL hand-offs between the shorter numpy calls.
    """

    filter: str = "auto"
    strength: float = 1.0
    height_range: float | None = None
    texture_size: float | None = None
    edges: str | None = None
    convention: str | None = None
    flip_x: bool = False
    invert: bool = False
    min_z: float = 0.0
    scales: tuple[tuple[float, float], ...] = ()
    bits: int | None = None
    signed: bool = False
    dither: bool = False
    seed: int = 0
    compat: str | None = None
    threads: int | None = None
    strip_rows: int = 32
    tile_cols: int = 0

    def check(self) -> None:
        """Raise :class:`OptionError` for an unknown choice or options that do not go together."""
        o = self
        if o.filter not in FILTERS:
            raise OptionError(f"--filter {o.filter!r} is unknown; use one of {', '.join(FILTERS)}")
        if o.edges is not None and o.edges not in EDGES:
            raise OptionError(f"--edges {o.edges!r} is unknown; use one of {', '.join(EDGES)}")
        if o.convention is not None and o.convention not in CONVENTIONS:
            raise OptionError(f"--convention {o.convention!r} is unknown; use opengl or directx")
        if o.bits not in (None, 8, 16, 32):
            raise OptionError(f"--bits {o.bits} is not supported; use 8, 16 or 32")
        if o.compat is not None and o.compat not in _profiles():
            raise OptionError(f"--compat {o.compat!r} is unknown; use one of "
                              f"{', '.join(_profiles())}")
        if (o.height_range is None) != (o.texture_size is None):
            raise OptionError("--height-range and --texture-size go together; give both or "
                              "neither")
        if o.texture_size is not None and not (o.texture_size > 0):
            raise OptionError("--texture-size must be positive (world units across the texture)")
        if not math.isfinite(o.strength):
            raise OptionError("--strength must be a finite number")
        if not 0 <= o.min_z < 1:
            raise OptionError("--min-z must be in [0, 1)")
        if o.signed and o.bits != 32:
            raise OptionError("--signed needs a float output (--bits 32, or an .exr output)")
        for sigma, weight in o.scales:
            if not (sigma > 0 and math.isfinite(sigma) and math.isfinite(weight)):
                raise OptionError(
                    f"--scales: sigma {sigma} / weight {weight} invalid; use SIGMA:WEIGHT"
                )
        if o.scales and sum(w for _, w in o.scales) == 0:
            raise OptionError("--scales: the weights sum to zero; give at least one non-zero "
                              "weight")


def input_bits_of(dtype: np.dtype[Any]) -> int:
    """8 for uint8, 16 for uint16, 32 for float (the depth a height map holds)."""
    if dtype == np.uint8:
        return 8
    if dtype == np.uint16:
        return 16
    return 32


def height_unit(dtype: np.dtype[Any]) -> float:
    """The 0..1 height of one step of ``dtype``: 1/255, 1/65535, 1 for floats."""
    return {np.dtype(np.uint8): 1 / 255, np.dtype(np.uint16): 1 / 65535}.get(np.dtype(dtype), 1.0)


def choose_filter(*, input_bits: int, output_bits: int, edges: str) -> str:
    """The ``auto`` rule: the cheapest filter whose error the input and output can hold.

    - 8-bit heights: ``sobel``. Banding (steps of 1/255) dominates every derivative's own
      error; Sobel's [1 2 1] smoothing across roughly halves the noise of a 2-tap difference,
      while a higher-order difference amplifies it.
    - 16-bit or float heights, 16/32-bit output and ``wrap`` edges: ``fft``, exact for
      periodic input, the only filter under 16-bit output quantisation (~0.001 degrees).
    - otherwise ``central4``: about 0.1 degrees RMS at wavelengths of 8 texels and up, under
      what 8-bit output rounding already costs (~0.17 degrees mean), at 5 taps.

    >>> choose_filter(input_bits=8, output_bits=8, edges="clamp")
    'sobel'
    >>> choose_filter(input_bits=16, output_bits=16, edges="wrap")
    'fft'
    """
    if input_bits <= 8:
        return "sobel"
    if output_bits >= 16 and edges == "wrap":
        return "fft"
    return "central4"


def select_height(
    pixels: npt.NDArray[Any],
    *,
    channel: str = "auto",
    weights: Sequence[float] = LUMA_709,
) -> npt.NDArray[Any]:
    """The height channel of an image, as a view where possible.

    Parameters
    ----------
    pixels : (H, W) or (H, W, C) uint8, uint16 or float
    channel : {"auto", "r", "g", "b", "a", "luma"}
        ``auto``: the single channel of a grey image (grey+alpha: the grey), luma of RGB(A).
    weights : 4 floats
        R, G, B, A weights for ``luma``.

    Returns
    -------
    (H, W) array of the input dtype, or float32 in 0..1 for ``luma`` of integer images.
    """
    if pixels.ndim == 2:
        if channel not in ("auto", "r", "luma"):
            raise InputError(f"has one channel; --channel {channel} needs RGB(A), use auto")
        return pixels
    nch = pixels.shape[2]
    if channel == "auto":
        channel = "r" if nch <= 2 else "luma"
    index = {"r": 0, "g": 1, "b": 2, "a": 3}
    if channel in index:
        i = index[channel]
        if nch <= 2 and channel == "a":
            i = 1
        elif i >= nch:
            raise InputError(f"has {nch} channel(s), no {channel!r}; choose another --channel")
        return pixels[..., i]
    w = np.asarray(weights[:nch], dtype=np.float32)
    w = w / w.sum()
    if np.issubdtype(pixels.dtype, np.integer):
        w = w / np.float32(np.iinfo(pixels.dtype).max)
    out = pixels[..., 0].astype(np.float32) * w[0]
    for i in range(1, len(w)):
        if w[i]:
            out += pixels[..., i].astype(np.float32) * w[i]
    return out


@dataclasses.dataclass(frozen=True)
class NormalPlan:
    """What :func:`height_to_normal` resolved from its options for one height map: the strip
    encoder's :class:`~nmbake.heightmap_strips.StripPlan` and the figures the report names."""

    strips: StripPlan
    filter: str
    strength: float
    edges: str
    convention: str
    bits: int
    input_bits: int
    size: tuple[int, int]  # (W, H)


def _profiles() -> dict[str, CompatProfile]:
    # Imported when --compat is given: a run without it never loads the other tools' rules.
    from nmbake.compat import PROFILES

    return PROFILES


def compat_profile(options: NormalOptions) -> CompatProfile | None:
    """The tool ``options.compat`` reproduces, or None: every ``--compat`` rule starts here."""
    return _profiles()[options.compat] if options.compat else None


def fixed_bits(options: NormalOptions) -> int | None:
    """The output depth ``options`` force (a ``--compat`` tool's), else None: the caller's."""
    profile = compat_profile(options)
    return profile.bits if profile is not None else None


def resolved_convention(options: NormalOptions) -> str:
    """The green convention of the map ``options`` make: ``options.convention``, else the
    ``--compat`` tool's, else :data:`DEFAULT_CONVENTION`."""
    profile = compat_profile(options)
    return options.convention or (profile.convention if profile else DEFAULT_CONVENTION)


def image_heights(
    pixels: npt.NDArray[Any], *, options: NormalOptions, channel: str = "auto", source_bits: int
) -> tuple[npt.NDArray[Any], int]:
    """The heights of an image's ``pixels`` and the depth they hold, as ``options`` read them:
    a ``--compat`` tool's own reader (``channel`` auto), else :func:`select_height` with the
    tool's or Rec. 709 weights. ``source_bits`` is the image's depth (32: float)."""
    profile = compat_profile(options)
    if profile is not None and profile.height_reader is not None and channel == "auto":
        if np.issubdtype(pixels.dtype, np.floating):
            raise InputError(f"--compat {profile.name} reads 8/16-bit images only")
        return profile.height_reader(pixels), 8
    weights = profile.height_weights if profile else LUMA_709
    return select_height(pixels, channel=channel, weights=weights), source_bits


def _heights(height: npt.NDArray[Any]) -> tuple[npt.NDArray[Any], int]:
    """``height`` checked and in a type the strips read (uint8, uint16 or float32), and the
    depth its type holds."""
    h = np.asarray(height)
    if h.dtype == np.bool_:
        h = h.astype(np.uint8) * np.uint8(255)
    if h.ndim != 2:
        raise InputError(f"height map must be 2-D (H, W), got shape {h.shape}")
    H, W = h.shape
    if H == 0 or W == 0:
        raise InputError("image has zero size; give a height map with pixels in it")
    if H == 1 and W == 1:
        raise InputError("image is 1 x 1 texel, which has no slopes; give at least 2 texels")
    in_bits = input_bits_of(h.dtype)
    if in_bits == 32:
        if not np.issubdtype(h.dtype, np.floating):
            h = h.astype(np.float32)
        nbad, first = first_nonfinite(h)
        if first is not None:
            raise InputError(
                f"height map has {nbad} NaN/Inf texel(s), the first at row {first[0]}, column "
                f"{first[1]}; replace them in the source (e.g. with the nearest valid height)"
            )
        if h.dtype != np.float32:
            h = h.astype(np.float32)
    return h, in_bits


def _kernels(o: NormalOptions, profile: CompatProfile | None, *, input_bits: int, bits: int,
             edges: str) -> tuple[tuple[tuple[Kernel, float], ...], str]:
    """The weighted kernels of ``o`` and the filter's name (``fft``: no kernel)."""
    if o.scales:
        total = sum(w for _, w in o.scales)
        return tuple((gaussian_derivative(s), w / total) for s, w in o.scales), "scales"
    if profile is not None:
        try:
            kern = profile.kernel(o.filter)
        except KeyError as exc:
            raise OptionError(str(exc.args[0])) from None
        return ((kern, 1.0),), kern.name
    chosen = o.filter
    if chosen == "auto":
        chosen = choose_filter(input_bits=input_bits, output_bits=bits, edges=edges)
    if chosen == "fft" and edges != "wrap":
        raise OptionError("--filter fft needs --edges wrap: the spectral derivative assumes the "
                          "map tiles")
    return (() if chosen == "fft" else ((KERNELS[chosen], 1.0),)), chosen


def _codes(o: NormalOptions, profile: CompatProfile | None, *, bits: int, convention: str
           ) -> tuple[float, float, float, float, float]:
    """x sign, y sign, z, code scale and code offset: ``code = n * scale + offset``."""
    if profile is not None:
        if bits != profile.bits:
            raise OptionError(f"--compat {profile.name} writes {profile.bits}-bit maps; use "
                              f"--bits {profile.bits}")
        x_sign, y_sign, z = profile.x_sign, profile.y_sign, profile.z
        scale, offset = profile.code_scale, profile.code_offset
    else:
        x_sign, y_sign, z = -1.0, 1.0, 1.0
        maxcode = 2**bits - 1
        if bits == 32:
            scale, offset = (1.0, 0.0) if o.signed else (0.5, 0.5)
        else:
            scale, offset = maxcode / 2, (maxcode + 1) / 2
    if convention != (profile.convention if profile else DEFAULT_CONVENTION):
        y_sign = -y_sign
    if o.flip_x:
        x_sign = -x_sign
    if o.invert:
        x_sign, y_sign = -x_sign, -y_sign
    return x_sign, y_sign, z, scale, offset


def plan_normals(options: NormalOptions, *, shape: tuple[int, int], dtype: np.dtype[Any],
                 input_bits: int) -> NormalPlan:
    """Resolve ``options`` (checked) for heights of ``shape`` and ``dtype`` holding
    ``input_bits``: filter, strength, edges, convention, depth, signs and code scale."""
    o = options
    H, W = shape
    profile = compat_profile(o)
    bits = o.bits if o.bits is not None else (8 if input_bits == 8 else 16)
    edges = o.edges or (profile.edges if profile else "clamp")
    convention = resolved_convention(o)
    kernels, chosen = _kernels(o, profile, input_bits=input_bits, bits=bits, edges=edges)
    unit = height_unit(dtype)
    strength = o.strength
    if o.height_range is not None and o.texture_size is not None:
        strength = o.height_range * W / o.texture_size
    x_sign, y_sign, z, scale, offset = _codes(o, profile, bits=bits, convention=convention)
    strips = StripPlan(
        kernels=kernels, radius=max((k.radius for k, _ in kernels), default=0),
        a=strength * unit, x_sign=x_sign, y_sign=y_sign, z=z, scale=scale, offset=offset,
        min_z=o.min_z, edges=edges, dither=o.dither and bits != 32, seed=o.seed,
    )
    return NormalPlan(strips=strips, filter=chosen, strength=strength, edges=edges,
                      convention=convention, bits=bits, input_bits=input_bits, size=(W, H))


def run_plan(height: npt.NDArray[Any], plan: NormalPlan, *, options: NormalOptions,
             out: npt.NDArray[Any] | None = None,
             progress: Callable[[int], None] | None = None
             ) -> tuple[npt.NDArray[Any], dict[str, Any]]:
    """Encode ``height`` (as :func:`_heights` gives it) by ``plan``; the pixels and report."""
    W, H = plan.size
    dtype = dtype_for_bits(plan.bits)
    if out is None:
        out = np.empty((H, W, 3), dtype=dtype)
    elif out.shape[:2] != (H, W) or out.shape[2] < 3 or out.dtype != dtype:
        raise ValueError(f"out must be ({H}, {W}, >=3) {dtype}")
    st = run_strips(height, out, plan.strips, threads=options.threads or os.cpu_count() or 1,
                    strip_rows=options.strip_rows, tile_cols=options.tile_cols,
                    spectral=plan.filter == "fft", progress=progress)
    report = {
        "filter": plan.filter,
        "filter_requested": options.filter,
        "kernel_radius": plan.strips.radius,
        "strength": plan.strength,
        "strength_from": "physical" if options.height_range is not None else "strength",
        "edges": plan.edges,
        "convention": plan.convention,
        "compat": options.compat,
        "bits": plan.bits,
        "input_bits": plan.input_bits,
        "size": [W, H],
        "max_tilt_deg": math.degrees(st["max_tilt"]),
        "mean_tilt_deg": math.degrees(st["tilt_sum"] / max(st["tilt_count"], 1)),
        "clipped_min_z": st["clipped"],
        "dither": plan.strips.dither,
    }
    if options.scales:
        report["scales"] = [[s, w] for s, w in options.scales]
    return out, report


def height_to_normal(
    height: npt.NDArray[Any],
    *,
    options: NormalOptions = NormalOptions(),  # noqa: B008 - frozen, never mutated
    out: npt.NDArray[Any] | None = None,
    progress: Callable[[int], None] | None = None,
    input_bits: int | None = None,
) -> tuple[npt.NDArray[Any], dict[str, Any]]:
    """Turn a height map into an encoded tangent-space normal map.

    Parameters
    ----------
    height : (H, W) uint8, uint16 or float
        Heights; integers are normalised by their range (255, 65535), floats taken as they are.
    options : NormalOptions
    out : (H, W, C) array, C >= 3, optional
        Where to write (only channels 0..2); its dtype must match the output depth.
    progress : callable, optional
        Called with the number of texels finished, as tiles complete.
    input_bits : int, optional
        Depth of the file the heights came from, when they were converted to float before
        (luma of an 8-bit RGB image is still 8-bit data for the ``auto`` rule).

    Returns
    -------
    pixels : (H, W, 3) uint8, uint16 or float32
        ``out`` when given.
    report : dict
        What was decided: filter, strength, convention, bits, edges, tilt statistics.

    Examples
    --------
    >>> px, rep = height_to_normal(np.zeros((4, 4), np.uint8))
    >>> px[0, 0].tolist(), rep["filter"]
    ([128, 128, 255], 'sobel')
    """
    options.check()
    h, in_bits = _heights(height)
    plan = plan_normals(options, shape=h.shape, dtype=h.dtype,
                        input_bits=input_bits if input_bits is not None else in_bits)
    return run_plan(h, plan, options=options, out=out, progress=progress)


def height_gradients(
    height: npt.NDArray[Any],
    *,
    options: NormalOptions = NormalOptions(),  # noqa: B008 - frozen, never mutated
    input_bits: int | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32],
           dict[str, Any]]:
    """Slopes ``dh/dcol``, ``dh/drow`` of the 0..1 heights, by the filter ``options`` choose,
    and the 0..1 heights themselves (after ``invert``).

    The slopes come out of :func:`height_to_normal` run at unit strength in float: from
    ``n = (-gx, gy, 1) / |.|``, ``gx = -n.x / n.z`` and ``gy = n.y / n.z``, so every filter,
    edge rule and band of the normal path applies unchanged.

    >>> gx, gy, h, _ = height_gradients(np.tile(np.arange(8, dtype=np.float32) * 0.1, (4, 1)))
    >>> round(float(gx[2, 3]), 6), round(float(gy[2, 3]), 6)
    (0.1, 0.0)
    """
    o = dataclasses.replace(
        options, bits=32, signed=True, strength=1.0, height_range=None, texture_size=None,
        convention="opengl", flip_x=False, min_z=0.0, compat=None, dither=False)
    n, report = height_to_normal(height, options=o, input_bits=input_bits)
    gx = -n[..., 0] / n[..., 2]
    gy = n[..., 1] / n[..., 2]
    h = np.asarray(height)
    h01 = h.astype(np.float32) * np.float32(height_unit(h.dtype))
    if options.invert:
        h01 = 1 - h01
    return gx.astype(np.float32), gy.astype(np.float32), h01, report
