"""Lit pictures of a normal map: the classic dot3 pixel shader, and the mesh it belongs to.

:func:`dot3` lights the map flat: decode, normalise, ``albedo * max(0, n . l)``. Lights are
given in tangent space, opengl axes (x right, y up the image, z out of it); the default comes
from the upper left (an object-space map is lit the same way, the light then in the map's
object axes). :func:`turntable` circles the light and :func:`contact_sheet` lays the
frames out. :func:`render_mesh` draws the mesh itself (:func:`render_mesh_lights` under
several lights), orthographic, with a z-buffer from :mod:`nmbake.raster`, shaded with the map
through the mesh's interpolated tangent frames (docs/conventions.md), so a map that disagrees
with the frames shows its seams.

Pictures are float32 RGB in 0..1, linear (what the shader computes).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

DEFAULT_LIGHT = (-1.0, 1.0, 1.0)
"""From the upper left, 45 degrees up (tangent space; for meshes, view space)."""
DEFAULT_ALBEDO = 0.75
BACKGROUND = 0.1


def _unit(v: npt.ArrayLike) -> npt.NDArray[np.float32]:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    length = float(np.linalg.norm(a))
    if not math.isfinite(length) or length == 0:
        raise ValueError(f"light {tuple(a)} has no direction; give a non-zero x,y,z")
    return (a / length).astype(np.float32)


def _albedo(albedo: npt.ArrayLike | float | None, shape: tuple[int, int]) -> npt.NDArray[
        np.float32]:
    if albedo is None:
        return np.full((*shape, 3), DEFAULT_ALBEDO, np.float32)
    a = np.asarray(albedo, dtype=np.float32)
    if a.ndim == 0:
        return np.full((*shape, 3), float(a), np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[2] == 1 or a.shape[2] == 2:
        a = np.repeat(a[..., :1], 3, axis=2)
    return np.ascontiguousarray(a[..., :3])


def albedo_to_unit(pixels: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """Image pixels (any depth) -> float 0..1 (colour images are used as stored)."""
    p = np.asarray(pixels)
    if np.issubdtype(p.dtype, np.integer):
        return p.astype(np.float32) / np.float32(np.iinfo(p.dtype).max)
    return np.clip(np.nan_to_num(p.astype(np.float32)), 0, 1)


def resample_nearest(image: npt.NDArray[Any], height: int, width: int) -> npt.NDArray[Any]:
    """Nearest-texel resize (for an albedo of another size than the map)."""
    h, w = image.shape[:2]
    rows = np.minimum((np.arange(height) + 0.5) * h / height, h - 1).astype(np.intp)
    cols = np.minimum((np.arange(width) + 0.5) * w / width, w - 1).astype(np.intp)
    return image[rows][:, cols]


def dot3(
    normals: npt.NDArray[np.float32],
    *,
    light: npt.ArrayLike = DEFAULT_LIGHT,
    albedo: npt.ArrayLike | float | None = None,
    ambient: float = 0.0,
) -> npt.NDArray[np.float32]:
    """``albedo * (ambient + (1 - ambient) * max(0, normalize(n) . normalize(light)))``.

    Parameters
    ----------
    normals : (H, W, 3) float
        Decoded normals in opengl axes (:func:`nmbake.encoding.decode_normals`).
    light : (3,) float
        Direction towards the light, tangent space.
    albedo : (H, W, 3) or (H, W) float 0..1, or a grey level; default 0.75 grey.
    ambient : float

    Examples
    --------
    >>> flat = np.zeros((1, 1, 3), np.float32); flat[..., 2] = 1
    >>> round(float(dot3(flat, light=(0, 0, 1), albedo=1.0)[0, 0, 0]), 3)
    1.0
    """
    n = np.asarray(normals, dtype=np.float32)
    l_ = _unit(light)
    length = np.sqrt(np.einsum("...k,...k->...", n, n))
    lam = np.einsum("...k,k->...", n, l_) / np.maximum(length, np.float32(1e-12))
    lam = np.clip(lam, 0, 1)
    shade = np.float32(ambient) + np.float32(1 - ambient) * lam
    return (_albedo(albedo, n.shape[:2]) * shade[..., None]).astype(np.float32)


def turntable_lights(count: int, *, elevation_deg: float = 45.0) -> list[tuple[float, ...]]:
    """``count`` light directions circling the map, the first from the upper left.

    >>> [tuple(round(c, 3) for c in l) for l in turntable_lights(2)]
    [(-0.5, 0.5, 0.707), (0.5, -0.5, 0.707)]
    """
    if count < 1:
        raise ValueError("a turntable needs at least one light")
    el = math.radians(elevation_deg)
    out = []
    for i in range(count):
        az = math.radians(135.0 + 360.0 * i / count)
        out.append((math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)))
    return out


def contact_sheet(images: list[npt.NDArray[np.float32]], *, columns: int | None = None,
                  gap: int = 2, background: float = BACKGROUND) -> npt.NDArray[np.float32]:
    """Lay equally sized (H, W, 3) pictures out in a grid, ``gap`` pixels apart."""
    if not images:
        raise ValueError("no pictures to lay out")
    h, w = images[0].shape[:2]
    cols = columns or math.ceil(math.sqrt(len(images)))
    rows = math.ceil(len(images) / cols)
    sheet = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), background,
                    np.float32)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        sheet[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w] = img
    return sheet


def turntable(normals: npt.NDArray[np.float32], count: int, *,
              albedo: npt.ArrayLike | float | None = None, ambient: float = 0.0,
              elevation_deg: float = 45.0) -> npt.NDArray[np.float32]:
    """A contact sheet of the map lit by :func:`turntable_lights`."""
    return contact_sheet([dot3(normals, light=lt, albedo=albedo, ambient=ambient)
                          for lt in turntable_lights(count, elevation_deg=elevation_deg)])


def view_basis(azimuth_deg: float, elevation_deg: float, up: str = "y") -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Right, up and towards-the-viewer axes of an orthographic camera.

    The camera sits at ``azimuth`` around the ``up`` axis (0 = looking along -z for y up,
    along +y for z up) and ``elevation`` above the horizon.
    """
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    if up == "y":
        world_up = np.array([0.0, 1.0, 0.0])
        to_viewer = np.array([math.cos(el) * math.sin(az), math.sin(el),
                              math.cos(el) * math.cos(az)])
    elif up == "z":
        world_up = np.array([0.0, 0.0, 1.0])
        to_viewer = np.array([math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az),
                              math.sin(el)])
    else:
        raise ValueError(f"up must be 'y' or 'z', not {up!r}")
    right = np.cross(world_up, to_viewer)
    if np.linalg.norm(right) < 1e-9:  # looking straight down the up axis
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    cam_up = np.cross(to_viewer, right)
    return right, cam_up, to_viewer


def sample_nearest(image: npt.NDArray[Any], uv: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """The texel of ``image`` (H, W, ...) under each uv (v up; wraps, as textures repeat)."""
    h, w = image.shape[:2]
    u = np.asarray(uv[:, 0], np.float64)
    v = np.asarray(uv[:, 1], np.float64)
    col = np.floor(np.mod(u, 1.0) * w).astype(np.intp) % w
    row = np.floor(np.mod(1.0 - v, 1.0) * h).astype(np.intp) % h
    return image[row, col]


def render_mesh(
    mesh: Any,
    normals: npt.NDArray[np.float32],
    *,
    size: int = 512,
    light: npt.ArrayLike = DEFAULT_LIGHT,
    albedo: npt.NDArray[np.float32] | float | None = None,
    azimuth_deg: float = 30.0,
    elevation_deg: float = 25.0,
    up: str = "y",
    ambient: float = 0.05,
    space: str = "tangent",
) -> npt.NDArray[np.float32]:
    """Render ``mesh`` orthographically, shaded with the normal map through its frames.

    Parameters
    ----------
    mesh : nmbake.mesh.Mesh
        With UVs, in world space; tangents are computed (MikkTSpace) when it has none and
        the map is in tangent space.
    normals : (H, W, 3) float
        The decoded map, opengl axes (tangent space), or the mesh's axes (object space).
    size : int
        Picture width and height in pixels.
    light : (3,) float
        Towards the light, in view space (x right, y up, z towards the viewer).
    albedo : (h, w, 3) float 0..1 texture, or a grey level
    azimuth_deg, elevation_deg, up : camera, see :func:`view_basis`
    ambient : float
    space : str
        ``tangent``: each texel goes through the interpolated frame (docs/conventions.md);
        ``object``: the texel is the shaded normal itself.

    Returns
    -------
    (size, size, 3) float32
    """
    return render_mesh_lights(mesh, normals, [light], size=size, albedo=albedo,
                              azimuth_deg=azimuth_deg, elevation_deg=elevation_deg, up=up,
                              ambient=ambient, space=space)[0]


def render_mesh_lights(
    mesh: Any,
    normals: npt.NDArray[np.float32],
    lights: list[Any],
    *,
    size: int = 512,
    albedo: npt.NDArray[np.float32] | float | None = None,
    azimuth_deg: float = 30.0,
    elevation_deg: float = 25.0,
    up: str = "y",
    ambient: float = 0.05,
    space: str = "tangent",
) -> list[npt.NDArray[np.float32]]:
    """:func:`render_mesh` under each of ``lights``: the camera does not move, so the mesh is
    rasterised, sampled and shaded once and only the lighting is done per light (a turntable
    otherwise repeats the geometry, about 90 % of each picture's time)."""
    from nmbake.raster import interpolate_frames, rasterize, shade

    if mesh.uvs is None:
        raise ValueError("the mesh has no UVs, so the map cannot be put on it")
    if space not in ("tangent", "object"):
        raise ValueError(f"space must be 'tangent' or 'object', not {space!r}")
    if space == "tangent" and mesh.tangents is None:
        from nmbake.tangents import mesh_with_tangents

        mesh, _ = mesh_with_tangents(mesh)
    right, cam_up, to_viewer = view_basis(azimuth_deg, elevation_deg, up)
    p = mesh.positions.astype(np.float64)
    sx, sy, depth = p @ right, p @ cam_up, -(p @ to_viewer)
    lo = np.array([sx.min(), sy.min()])
    span = max(float(sx.max() - lo[0]), float(sy.max() - lo[1]), 1e-12) * 1.1
    centre = np.array([(sx.max() + sx.min()) / 2, (sy.max() + sy.min()) / 2])
    screen = (np.stack([sx, sy], axis=1) - centre) / span + 0.5
    r = rasterize(screen, mesh.triangles, size, size, depth=depth)
    if mesh.normals is None:
        from nmbake.mesh import smooth_normals

        mesh = mesh.replace(normals=smooth_normals(mesh.positions, mesh.triangles))
    if r.n_covered == 0:
        return [np.full((size, size, 3), BACKGROUND, np.float32) for _ in lights]
    uv = r.interpolate(mesh.uvs, mesh.triangles)
    nmap = sample_nearest(np.asarray(normals, np.float32), uv)
    if space == "object":
        nn = r.interpolate(mesh.normals, mesh.triangles)
        length = np.sqrt(np.einsum("ij,ij->i", nmap, nmap))
        s = nmap / np.maximum(length, np.float32(1e-20))[:, None]
    else:
        t, b, nn = interpolate_frames(r, mesh.triangles, mesh.normals, mesh.tangents)
        s = shade(nmap, t, b, nn)
    # Two-sided: a surface seen from behind is lit as seen from its front.
    s = np.where((nn @ to_viewer.astype(np.float32) < 0)[:, None], -s, s)
    if albedo is None or np.ndim(albedo) == 0:
        col = np.full((len(uv), 3), DEFAULT_ALBEDO if albedo is None else float(albedo),
                      np.float32)
    else:
        col = sample_nearest(_albedo(albedo, np.shape(albedo)[:2]), uv)
    pictures = []
    for light in lights:
        lv = _unit(light).astype(np.float64)
        l_world = (lv[0] * right + lv[1] * cam_up + lv[2] * to_viewer).astype(np.float32)
        lam = np.clip(s @ l_world, 0, 1)
        out = np.full((size * size, 3), BACKGROUND, np.float32)
        out[r.index] = col * (np.float32(ambient) + np.float32(1 - ambient) * lam)[:, None]
        pictures.append(out.reshape(size, size, 3))
    return pictures


def to_8bit(picture: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
    """0..1 float -> uint8 with rounding."""
    return np.floor(np.clip(picture, 0, 1) * 255 + 0.5).astype(np.uint8)
