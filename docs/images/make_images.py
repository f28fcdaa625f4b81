"""Render the README's example images: the Cornell box and its passes side by side.

    .venv/bin/python docs/images/make_images.py

Renders examples/cornell_box.py with ./vpl-render into a multilayer EXR (out/), then
writes small 8-bit PNGs here, tone-mapped as Blender's Standard view transform does
(clip to [0, 1], sRGB transfer curve).
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]
from blender_util import passes_from_exr  # noqa: E402  (the tests' EXR reader)

SIZE = 192
SETTINGS = ("aa_samples=8", "direct_samples=2", "global_samples=1", "num_vpls=4096", "vpl_passes=4", "max_bounces=4",
            "use_local=1", "clamp=0.1")
PASS_ORDER = ("VPL Direct", "VPL Global", "VPL Local", "Combined")
GAP = 4   # pixels between the passes


def srgb(linear):
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def write_png(path, rgb):
    pixels = np.round(srgb(rgb) * 255).astype(np.uint8)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, "uint8"))
    out.write_image(np.ascontiguousarray(pixels))
    out.close()


def main():
    subprocess.run([str(REPO / "vpl-render"), "--resolution", f"{SIZE}x{SIZE}", "-o", str(REPO / "out" / "readme_#"),
                    "-F", "OPEN_EXR_MULTILAYER", "-f", "1", "--", *SETTINGS], check=True)
    exr = REPO / "out" / "readme_1.exr"
    passes = passes_from_exr(exr)
    write_png(HERE / "cornell_box.png", passes["Combined"][..., :3])
    strip = np.ones((SIZE, len(PASS_ORDER) * SIZE + (len(PASS_ORDER) - 1) * GAP, 3))
    for k, name in enumerate(PASS_ORDER):
        strip[:, k * (SIZE + GAP): k * (SIZE + GAP) + SIZE] = passes[name][..., :3]
    write_png(HERE / "passes.png", strip)


if __name__ == "__main__":
    main()
