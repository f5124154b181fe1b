"""Embree 4 called directly: scenes over the bake's own arrays, and its ray query for the
compiled loops.

embreex (the dependency that ships ``libembree4``) copies every vertex and index into
Embree's buffers in a Python-level loop (0.52 s per million triangles) and casts from Python
one batch at a time. Here the same library is loaded with :mod:`ctypes`: the scene shares
the float32 positions and int32 triangles the bake holds anyway (no copy, nothing uploaded),
and ``rtcIntersect1`` is handed to the numba kernels as a function, so a batch is cast and
shaded in one compiled loop without the GIL. The scene is built as embreex builds it (robust
flag, medium quality), so every hit is the same, bit for bit (tested).
"""

from __future__ import annotations

import ctypes
import glob
import os
import threading
from typing import Any

import numpy as np
import numpy.typing as npt

_ROBUST = 1 << 2  # RTC_SCENE_FLAG_ROBUST: embreex's flag (watertight edges)
_TRIANGLE = 0  # RTC_GEOMETRY_TYPE_TRIANGLE
_INDEX, _VERTEX = 0, 1  # RTC_BUFFER_TYPE_INDEX / _VERTEX
_UINT3, _FLOAT3 = 0x5003, 0x9003  # RTC_FORMAT_UINT3 / _FLOAT3
_OUT_OF_MEMORY = 4  # RTC_ERROR_OUT_OF_MEMORY
_LOCK = threading.Lock()
_LIB: dict[str, Any] = {}


def _library_path() -> str | None:
    """The ``libembree4`` that embreex ships (or None)."""
    try:
        import embreex
    except ImportError:
        return None
    root = os.path.dirname(os.path.dirname(os.path.abspath(embreex.__file__)))
    found = sorted(glob.glob(os.path.join(root, "embreex.libs", "libembree4*.so*")))
    return found[0] if found else None


def _declare(lib: Any) -> None:
    vp, sz, u32, i32 = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int
    for name, res, args in (
        ("rtcNewDevice", vp, [ctypes.c_char_p]), ("rtcNewScene", vp, [vp]),
        ("rtcSetSceneFlags", None, [vp, i32]), ("rtcNewGeometry", vp, [vp, i32]),
        ("rtcSetSharedGeometryBuffer", None, [vp, i32, u32, i32, vp, sz, sz, sz]),
        ("rtcCommitGeometry", None, [vp]), ("rtcAttachGeometry", u32, [vp, vp]),
        ("rtcReleaseGeometry", None, [vp]), ("rtcCommitScene", None, [vp]),
        ("rtcReleaseScene", None, [vp]), ("rtcGetDeviceError", i32, [vp]),
    ):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    # Pointers as integers: the kernels hold addresses, not ctypes objects (same x86-64 ABI).
    lib.rtcIntersect1.restype = None
    lib.rtcIntersect1.argtypes = [sz, sz, sz]


def library() -> dict[str, Any] | None:
    """The loaded library, its device and ``rtcIntersect1``; None where it cannot load (the
    bake then casts through embreex)."""
    with _LOCK:
        if not _LIB:
            path = _library_path()
            try:
                lib = ctypes.CDLL(path) if path else None
                if lib is not None:
                    _declare(lib)
            except (OSError, AttributeError):
                lib = None
            device = lib.rtcNewDevice(None) if lib is not None else None
            _LIB.update(lib=lib if device else None, device=device,
                        intersect=lib.rtcIntersect1 if device else None)
        return _LIB if _LIB["lib"] is not None else None


class Scene:
    """A committed Embree scene of one triangle mesh over shared arrays.

    ``positions`` (V, 3) float32 is copied once into a buffer with the 4 bytes of slack
    Embree's vector loads read past the last vertex; ``triangles`` (F, 3) int32 is shared as
    it is (indices below 2**31 have the same bits as uint32). Both are kept alive here.
    """

    def __init__(self, positions: npt.NDArray[np.float32], triangles: npt.NDArray[np.int32]):
        lib = library()
        if lib is None:  # pragma: no cover - embreex ships the library
            raise RuntimeError("libembree4 could not be loaded")
        self._lib = lib["lib"]
        self.intersect = lib["intersect"]
        n = positions.size
        self._vertices = np.empty(n + 1, np.float32)
        self._vertices[:n] = positions.reshape(-1)
        self._vertices[n] = 0
        self._triangles = np.ascontiguousarray(triangles, np.int32)
        device = lib["device"]
        self.handle = self._lib.rtcNewScene(device)
        self._lib.rtcSetSceneFlags(self.handle, _ROBUST)
        geom = self._lib.rtcNewGeometry(device, _TRIANGLE)
        self._lib.rtcSetSharedGeometryBuffer(geom, _VERTEX, 0, _FLOAT3,
                                             self._vertices.ctypes.data, 0, 12, len(positions))
        self._lib.rtcSetSharedGeometryBuffer(geom, _INDEX, 0, _UINT3,
                                             self._triangles.ctypes.data, 0, 12,
                                             len(self._triangles))
        self._lib.rtcCommitGeometry(geom)
        self._lib.rtcAttachGeometry(self.handle, geom)
        self._lib.rtcReleaseGeometry(geom)
        self._lib.rtcCommitScene(self.handle)  # the BVH build (Embree's threads, no GIL)
        err = self._lib.rtcGetDeviceError(device)
        if err:
            if self.handle:
                self._lib.rtcReleaseScene(self.handle)
            self.handle = None
            if err == _OUT_OF_MEMORY:
                raise MemoryError(f"Embree could not build the scene (error {err})")
            raise RuntimeError(f"Embree could not build the scene (error {err})")

    def __del__(self) -> None:
        if getattr(self, "handle", None):
            self._lib.rtcReleaseScene(self.handle)
            self.handle = None
