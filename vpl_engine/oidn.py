"""Intel Open Image Denoise through ctypes: the library Blender ships, found by the caller.

Blender links OpenImageDenoise as a shared library (`lib/` of the bpy module and of a
Linux install, `blender.shared/` next to blender.exe on Windows, `Contents/Resources/lib`
of the macOS bundle); a build that links it statically has its symbols in the process
itself, which `path=None` looks in. The engine side knows Blender's folders and passes
them to find_library(); this module never imports bpy.

denoise() runs OIDN's "RT" filter on HDR colour with the albedo and normal guides, as
Cycles' OpenImageDenoise with Prefilter: Accurate does: each guide is first denoised by
an "RT" filter of its own, then the colour filter is told the guides are clean
(cleanAux), so it keeps their edges instead of their noise.
"""
import ctypes
import os
import sys

import numpy as np

# OIDN's C API (oidn.h, version 2): enums and the names of the shared library.
DEVICE_TYPE_CPU = 1
FORMAT_FLOAT3 = 3
ERROR_NONE = 0
LIBRARY_NAMES = {
    "linux": ("libOpenImageDenoise.so.2", "libOpenImageDenoise.so"),
    "win32": ("OpenImageDenoise.dll",),
    "darwin": ("libOpenImageDenoise.2.dylib", "libOpenImageDenoise.dylib"),
}


class OIDNError(RuntimeError):
    """The library cannot be loaded or a filter fails; the message says which and why."""


def find_library(folders):
    """The first OpenImageDenoise shared library in `folders` (for this platform), or None."""
    names = LIBRARY_NAMES.get("linux" if sys.platform.startswith("linux") else sys.platform, ())
    for folder in folders:
        for name in names:
            path = os.path.join(folder, name)
            if os.path.isfile(path):
                return path
    return None


_loaded = {}   # path (None: this process) -> the ctypes library with its prototypes set


def load(path):
    """The library at `path` (None: the symbols of this process) -> ctypes.CDLL; OIDNError
    naming the path when it cannot be loaded or lacks the OIDN API."""
    if path in _loaded:
        return _loaded[path]
    where = f"'{path}'" if path else "the running process"
    try:
        lib = ctypes.CDLL(path)
    except (OSError, TypeError) as exc:
        raise OIDNError(f"cannot load OpenImageDenoise from {where}: {exc}") from None
    if not hasattr(lib, "oidnNewDevice"):
        raise OIDNError(f"{where} is not OpenImageDenoise (it has no oidnNewDevice)")
    p, s = ctypes.c_void_p, ctypes.c_char_p
    size = ctypes.c_size_t
    for name, restype, argtypes in (
            ("oidnNewDevice", p, [ctypes.c_int]),
            ("oidnSetDeviceInt", None, [p, s, ctypes.c_int]),
            ("oidnCommitDevice", None, [p]),
            ("oidnGetDeviceError", ctypes.c_int, [p, ctypes.POINTER(s)]),
            ("oidnReleaseDevice", None, [p]),
            ("oidnNewFilter", p, [p, s]),
            ("oidnSetSharedFilterImage", None, [p, s, p, ctypes.c_int, size, size, size, size, size]),
            ("oidnSetFilterBool", None, [p, s, ctypes.c_bool]),
            ("oidnCommitFilter", None, [p]),
            ("oidnExecuteFilter", None, [p]),
            ("oidnReleaseFilter", None, [p])):
        function = getattr(lib, name)
        function.restype, function.argtypes = restype, argtypes
    _loaded[path] = lib
    return lib


def _check(lib, device, doing):
    message = ctypes.c_char_p()
    if lib.oidnGetDeviceError(device, ctypes.byref(message)) != ERROR_NONE:
        text = message.value.decode(errors="replace") if message.value else "unknown error"
        raise OIDNError(f"OpenImageDenoise failed to {doing}: {text}")


def _run_filter(lib, device, images, output, clean_aux=False):
    """One "RT" filter over the float32 (H, W, 3) C-contiguous `images` {name: array}, HDR
    when it has a colour image, writing `output` (which may be one of them)."""
    height, width = output.shape[:2]
    handle = lib.oidnNewFilter(device, b"RT")
    _check(lib, device, "create a filter")
    try:
        for name, image in (*images.items(), ("output", output)):
            lib.oidnSetSharedFilterImage(handle, name.encode(), image.ctypes.data, FORMAT_FLOAT3,
                                         width, height, 0, 12, 12 * width)
        if "color" in images:
            lib.oidnSetFilterBool(handle, b"hdr", True)
        lib.oidnSetFilterBool(handle, b"cleanAux", clean_aux)
        lib.oidnCommitFilter(handle)
        _check(lib, device, "set up its filter")
        lib.oidnExecuteFilter(handle)
        _check(lib, device, "run its filter")
    finally:
        lib.oidnReleaseFilter(handle)


def denoise(color, albedo, normal, path=None, threads=0):
    """OIDN's RT filter on `color` (H, W, >=3, scene-linear HDR) guided by `albedo` and
    `normal` (H, W, >=3; each prefiltered first) -> float32 (H, W, 3). `path`: the
    library (None: this process's symbols); `threads`: 0 lets OIDN use every core."""
    lib = load(path)

    def rgb(image):
        return np.ascontiguousarray(np.asarray(image)[..., :3], np.float32)
    color = np.maximum(rgb(color), 0.0)
    albedo = np.clip(rgb(albedo), 0.0, 1.0)   # OIDN takes albedos in [0, 1]
    normal = np.clip(rgb(normal), -1.0, 1.0)
    output = np.empty_like(color)
    device = lib.oidnNewDevice(DEVICE_TYPE_CPU)
    if not device:
        raise OIDNError("OpenImageDenoise could not create a CPU device")
    try:
        if threads:
            lib.oidnSetDeviceInt(device, b"numThreads", int(threads))
        lib.oidnCommitDevice(device)
        _check(lib, device, "start its CPU device")
        for name, guide in (("albedo", albedo), ("normal", normal)):
            _run_filter(lib, device, {name: guide}, guide)
        _run_filter(lib, device, {"color": color, "albedo": albedo, "normal": normal}, output, clean_aux=True)
    finally:
        lib.oidnReleaseDevice(device)
    return output
