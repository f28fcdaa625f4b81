"""Blender images -> vpl_engine.Texture in scene-linear float32, rows top-down.

Files are read with OpenImageIO (packed images from their packed bytes, generated images
from `image.pixels`); the image's colour space is honoured: sRGB is decoded with the
exact sRGB curve, Non-Color / linear spaces are kept raw, anything else goes through
Blender's own OCIO config. A missing or unreadable image becomes a 1x1 magenta texture,
as Cycles shows it, and a warning names the file. Decoded images are kept between
exports (ImageCache) while the image's state is unchanged.
"""
import os
import tempfile
from dataclasses import dataclass, field

import bpy
import numpy as np
import OpenImageIO as oiio

from ..vpl_engine import scene as vscene
from ..vpl_engine import bsdf
from ..vpl_engine.bsdf import is_program

MAGENTA = (1.0, 0.0, 1.0)
# Blender's colour -> float conversion (scene-linear Rec.709 luminance, as Cycles' rgb_to_gray).
LUMINANCE = bsdf.LUMINANCE.astype(np.float32)
_RAW_SPACES = {"Non-Color", "Linear Rec.709", "Linear", "Raw", "Linear CIE-XYZ E", "Generic Data"}
_SRGB_SPACES = {"sRGB", "sRGB Encoded Rec.709 (sRGB)"}
# Values per band when an image is flipped or decoded in place (bounds the temporaries).
_CHUNK_VALUES = 1 << 22


def srgb_to_linear(c):
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((np.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _blender_ocio_config():
    """Blender's own OCIO config (its colour space names), or $OCIO."""
    folder = bpy.utils.system_resource("DATAFILES", path="colormanagement")
    path = os.path.join(folder, "config.ocio") if folder else ""
    return path if os.path.isfile(path) else os.environ.get("OCIO", "")


@dataclass
class _Decoded:
    """One image in scene-linear RGBA, what reading it warned, and its textures by use."""
    state: tuple
    rgba: np.ndarray
    warnings: list
    textures: dict = field(default_factory=dict)


class ImageCache:
    """Decoded images kept between exports, keyed by the image datablock.

    An entry is read again when the image's state (file, source, colour space, size,
    packed data, file time...) differs or after `forget()` (the depsgraph updated the
    image). Pixels edited in place from Python change none of that: Blender does not
    tag them either."""

    def __init__(self):
        self._images = {}

    def forget(self, image_key):
        self._images.pop(image_key, None)

    def keep_only(self, image_keys):
        """Let go of the images not in `image_keys` (those of the last export)."""
        self._images = {key: entry for key, entry in self._images.items() if key in image_keys}

    def decoded(self, image):
        key = image_key(image)
        state = _state(image)
        entry = self._images.get(key)
        if entry is None or entry.state != state:
            warnings = []
            try:
                rgba, encoded = _read(image)
                rgba = _to_linear(image, rgba, warnings) if encoded else rgba
            except OSError as error:
                warnings.append(f"texture missing or unreadable, rendered magenta: {error}")
                rgba = np.array([[[*MAGENTA, 1.0]]], np.float32)
            entry = self._images[key] = _Decoded(state, rgba, warnings)
        return entry

    def cached(self, key):
        return self._images[key]

    def holds(self, key):
        return key in self._images

    def put(self, key, rgba, name, textures=None):
        """Keep computed RGBA pixels (a baked material input) under `key`, as an image, or
        with `textures` ({use: texture}) ready-made stand-ins of its textures."""
        entry = self._images[key] = _Decoded((name,), rgba, [], dict(textures or {}))
        return entry


def image_key(image):
    return image.as_pointer() if image is not None else 0


def _state(image):
    if image is None:
        return ()
    path = bpy.path.abspath(image.filepath, library=image.library)
    packed = image.packed_file
    return (image.name, path, os.path.getmtime(path) if os.path.isfile(path) else None, image.source,
            image.colorspace_settings.name, image.colorspace_settings.is_data, image.alpha_mode,
            packed.size if packed is not None else None, tuple(image.size), image.is_float, image.is_dirty,
            image.generated_type, tuple(image.generated_color), image.generated_width, image.generated_height)


class TextureTable:
    """Textures of one export, each image read once per (colour space, channel use).

    `index(image, use)` -> index into `textures`; use is 'color' (RGB), 'value'
    (colour converted to a float as Blender does) or 'alpha'. Decoded images come from
    `images` (an ImageCache kept between exports); what reading an image warned is
    repeated in `warnings` when this export first uses it. While `touched` is a list,
    every (image key, use) indexed is appended to it (materials record theirs).
    """

    def __init__(self, warnings, images=None):
        self.textures = []
        self.touched = None
        self._index = {}
        self.used_images = set()   # image keys this export uses
        self._images = images if images is not None else ImageCache()
        self._warnings = warnings

    def index(self, image, use):
        return self._register(image_key(image), use, lambda: self._images.decoded(image))

    def register(self, key, use):
        """index() by image key, of an image decoded in this export or an earlier one."""
        return self._register(key, use, lambda: self._images.cached(key))

    def add_baked(self, key, rgba, use, name):
        """index() of computed (H, W, 4) scene-linear pixels kept under `key` (not an
        image datablock's), replacing what that key held."""
        return self._add_computed(key, use, self._images.put(key, rgba, name))

    def computed(self, key, use):
        """index() of pixels add_baked kept under `key` in this export or an earlier one
        (while the ImageCache holds them), or None."""
        return self.register(key, use) if self._images.holds(key) else None

    def add_program(self, key, program, use):
        """index() of an export.nodes.Program kept under `key`: the core evaluates it at
        its hits, in place of a texture."""
        return self._add_computed(key, use, self._images.put(key, None, program.name, {use: program}))

    def _add_computed(self, key, use, entry):
        self._index.pop((key, use), None)   # what `key` held earlier in this export is replaced
        return self._register(key, use, lambda: entry)

    def _register(self, key, use, decoded):
        if self.touched is not None:
            self.touched.append((key, use))
        if (key, use) not in self._index:
            entry = self._use(key, decoded())
            texture = entry.textures.get(use)
            if texture is None:
                rgba = entry.rgba
                if use == "color":
                    pixels = rgba[:, :, :3]
                elif use == "alpha":
                    pixels = rgba[:, :, 3:4]
                else:
                    pixels = (rgba[:, :, :3] @ LUMINANCE)[:, :, None]
                name = entry.state[0] if entry.state else "missing image"
                texture = entry.textures[use] = vscene.Texture(f"{name} ({use})", pixels)
            self._index[(key, use)] = len(self.textures)
            self.textures.append(texture)
        return self._index[(key, use)]

    def _use(self, key, entry):
        if key not in self.used_images:
            self.used_images.add(key)
            self._warnings.extend(entry.warnings)
        return entry

    def mean(self, index):
        """The texture's average (per channel), for uses that cannot vary per texel."""
        texture = self.textures[index]
        if is_program(texture):   # its mean over the probe points it was checked with
            return texture.mean
        return texture.pixels.reshape(-1, texture.pixels.shape[2]).mean(axis=0)

    def linear_rgba(self, image):
        """(H, W, 4) scene-linear float32 top-down of a Blender image (magenta if unreadable)."""
        return self._use(image_key(image), self._images.decoded(image)).rgba


def _read(image):
    """(H, W, 4) float32 top-down, and whether it still needs the colour space decoded."""
    if image is None:
        raise OSError("image texture node without an image")
    if image.source in {"SEQUENCE", "MOVIE", "TILED"}:
        raise OSError(f"'{image.name}': {image.source.lower()} images are not supported")
    if image.source == "GENERATED":
        return _from_blender_pixels(image), not image.is_float
    if image.packed_file is not None:
        suffix = os.path.splitext(image.filepath)[1] or ".png"
        with tempfile.NamedTemporaryFile(suffix=suffix, delete=False) as f:
            f.write(image.packed_file.data)
        try:
            return _read_file(f.name, f"'{image.name}' (packed)"), True
        finally:
            os.unlink(f.name)
    path = bpy.path.abspath(image.filepath, library=image.library)
    return _read_file(path, path), True


def _from_blender_pixels(image):
    width, height = image.size
    if width == 0 or height == 0:
        raise OSError(f"'{image.name}' has no pixels")
    flat = np.empty(width * height * image.channels, np.float32)
    image.pixels.foreach_get(flat)
    return _rgba(_flip_rows(flat.reshape(height, width, image.channels)))


def _flip_rows(px):
    """`px` upside down, in place (no second copy of a large image), and returned."""
    height = px.shape[0]
    step = max(1, _CHUNK_VALUES // max(px[0].size, 1))
    for top in range(0, height // 2, step):
        rows = np.arange(top, min(top + step, height // 2))
        px[rows], px[height - 1 - rows] = px[height - 1 - rows], px[rows].copy()
    return px


def _to_linear(image, rgba, warnings):
    space = image.colorspace_settings.name
    if space in _RAW_SPACES or image.colorspace_settings.is_data:
        return rgba
    if space in _SRGB_SPACES:   # decoded in place, a band of rows at a time: no copies of a large image
        if not rgba.flags.writeable:
            rgba = rgba.copy()
        step = max(1, _CHUNK_VALUES // max(rgba[0].size, 1))
        for top in range(0, rgba.shape[0], step):
            band = rgba[top:top + step, :, :3]
            band[...] = srgb_to_linear(band)
        return rgba
    src = oiio.ImageBuf(np.ascontiguousarray(rgba))
    out = oiio.ImageBufAlgo.colorconvert(src, space, "scene_linear", colorconfig=_blender_ocio_config())
    if out.has_error:
        warnings.append(f"texture '{image.name}': colour space '{space}' not converted "
                        f"({out.geterror()}), used as linear")
        return rgba
    return out.get_pixels(oiio.FLOAT).reshape(rgba.shape)


def _read_file(path, label):
    inp = oiio.ImageInput.open(path)
    if inp is None:
        oiio.geterror()
        raise OSError(f"cannot read {label}")
    try:
        pixels = inp.read_image(0, 0, 0, inp.spec().nchannels, "float")
    finally:
        inp.close()
    if pixels is None:
        raise OSError(f"cannot decode {label}")
    return _rgba(np.asarray(pixels, np.float32).reshape(pixels.shape[0], pixels.shape[1], -1))


def _rgba(px):
    channels = px.shape[2]
    if channels == 1:
        px = np.concatenate([np.repeat(px, 3, axis=2), np.ones_like(px)], axis=2)
    elif channels == 2:
        px = np.concatenate([np.repeat(px[:, :, :1], 3, axis=2), px[:, :, 1:2]], axis=2)
    elif channels == 3:
        px = np.concatenate([px, np.ones_like(px[:, :, :1])], axis=2)
    return np.ascontiguousarray(px[:, :, :4], dtype=np.float32)
