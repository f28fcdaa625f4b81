"""Blender images -> vpl_engine.Texture in scene-linear float32, rows top-down.

Files are read with OpenImageIO (packed images from their packed bytes, generated images
from `image.pixels`); the image's colour space is honoured: sRGB is decoded with the
exact sRGB curve, Non-Color / linear spaces are kept raw, anything else goes through
Blender's own OCIO config. A missing or unreadable image becomes a 1x1 magenta texture,
as Cycles shows it, and a warning names the file.
"""
import os
import tempfile

import bpy
import numpy as np
import OpenImageIO as oiio

from ..vpl_engine import scene as vscene

MAGENTA = (1.0, 0.0, 1.0)
# Blender's colour -> float conversion (scene-linear Rec.709 luminance, as Cycles' rgb_to_gray).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)
_RAW_SPACES = {"Non-Color", "Linear Rec.709", "Linear", "Raw", "Linear CIE-XYZ E", "Generic Data"}
_SRGB_SPACES = {"sRGB", "sRGB Encoded Rec.709 (sRGB)"}


def srgb_to_linear(c):
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((np.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _blender_ocio_config():
    """Blender's own OCIO config (its colour space names), or $OCIO."""
    folder = bpy.utils.system_resource("DATAFILES", path="colormanagement")
    path = os.path.join(folder, "config.ocio") if folder else ""
    return path if os.path.isfile(path) else os.environ.get("OCIO", "")


class TextureTable:
    """Textures of one export, each image read once per (colour space, channel use).

    `index(image, use)` -> index into `textures`; use is 'color' (RGB), 'value'
    (colour converted to a float as Blender does) or 'alpha'.
    """

    def __init__(self, warnings):
        self.textures = []
        self._index = {}
        self._pixels = {}
        self._warnings = warnings

    def index(self, image, use):
        key = (image.as_pointer() if image is not None else 0, use)
        if key not in self._index:
            rgba = self.linear_rgba(image)
            if use == "color":
                pixels = rgba[:, :, :3]
            elif use == "alpha":
                pixels = rgba[:, :, 3:4]
            else:
                pixels = (rgba[:, :, :3] @ LUMINANCE)[:, :, None]
            name = image.name if image is not None else "missing image"
            self._index[key] = len(self.textures)
            self.textures.append(vscene.Texture(f"{name} ({use})", pixels))
        return self._index[key]

    def mean(self, index):
        """The texture's average (per channel), for uses that cannot vary per texel."""
        return self.textures[index].pixels.reshape(-1, self.textures[index].pixels.shape[2]).mean(axis=0)

    def linear_rgba(self, image):
        """(H, W, 4) scene-linear float32 top-down of a Blender image (magenta if unreadable)."""
        key = image.as_pointer() if image is not None else 0
        if key not in self._pixels:
            try:
                rgba, encoded = self._read(image)
                self._pixels[key] = self._to_linear(image, rgba) if encoded else rgba
            except OSError as error:
                self._warnings.append(f"texture missing or unreadable, rendered magenta: {error}")
                self._pixels[key] = np.array([[[*MAGENTA, 1.0]]], np.float32)
        return self._pixels[key]

    def _read(self, image):
        """(H, W, 4) float32 top-down, and whether it still needs the colour space decoded."""
        if image is None:
            raise OSError("image texture node without an image")
        if image.source in {"SEQUENCE", "MOVIE", "TILED"}:
            raise OSError(f"'{image.name}': {image.source.lower()} images are not supported")
        if image.source == "GENERATED":
            return self._from_blender_pixels(image), not image.is_float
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

    @staticmethod
    def _from_blender_pixels(image):
        width, height = image.size
        if width == 0 or height == 0:
            raise OSError(f"'{image.name}' has no pixels")
        flat = np.empty(width * height * image.channels, np.float32)
        image.pixels.foreach_get(flat)
        px = flat.reshape(height, width, image.channels)[::-1]
        return _rgba(px)

    def _to_linear(self, image, rgba):
        space = image.colorspace_settings.name
        if space in _RAW_SPACES or image.colorspace_settings.is_data:
            return rgba
        if space in _SRGB_SPACES:
            return np.concatenate([srgb_to_linear(rgba[:, :, :3]), rgba[:, :, 3:]], axis=2)
        src = oiio.ImageBuf(np.ascontiguousarray(rgba))
        out = oiio.ImageBufAlgo.colorconvert(src, space, "scene_linear", colorconfig=_blender_ocio_config())
        if out.has_error:
            self._warnings.append(f"texture '{image.name}': colour space '{space}' not converted "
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
