"""Merge border-render tiles (EXR, cropped to their border) into the full frame, exactly.

    python merge_tiles.py --tiles-x NX --tiles-y NY --output FRAME.exr TILE...
    blender -b --factory-startup --python merge_tiles.py -- --tiles-x NX ...

TILE files come row by row from the bottom row up (Blender's border y runs bottom-up),
left to right within a row: tile (column i, row j) is the render with border
x in [i/NX, (i+1)/NX], y in [j/NY, (j+1)/NY] and Crop to Border on. Shared edges give
the same pixel in both neighbours, so the tiles partition the frame and each one's
place follows from the sizes of the tiles left of and below it; no resolution or
rounding rule needs repeating here. Every part (subimage) and channel of the tiles is
merged in its own pixel type, so a multilayer EXR with every pass merges bit for bit.
Needs numpy and the OpenImageIO Python module (Blender's official builds ship it).
"""
import argparse
import os
import sys

import numpy as np
import OpenImageIO as oiio


class MergeError(Exception):
    """Tiles that do not fit together; the message says which."""


def read_parts(path):
    """[(ImageSpec, pixels (H, W, C) top-down in the file's pixel type)] per subimage."""
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise MergeError(f"cannot read '{path}': {oiio.geterror()}")
    parts = []
    try:
        subimage = 0
        while image.seek_subimage(subimage, 0):
            spec = image.spec()
            # The explicit-subimage overload: the (chbegin, chend) one fails on multi-part files.
            pixels = image.read_image(subimage, 0, 0, spec.nchannels, spec.format)
            if pixels is None:
                raise MergeError(f"cannot read '{path}' part {subimage}: {image.geterror()}")
            parts.append((oiio.ImageSpec(spec), pixels.reshape(spec.height, spec.width, spec.nchannels)))
            subimage += 1
    finally:
        image.close()
    return parts


def layout(sizes, tiles_x, tiles_y):
    """Pixel offsets of the tiles from (width, height) per tile (bottom row first) ->
    (frame width, frame height, [(x0, y0 from the top)] per tile)."""
    grid = [[sizes[j * tiles_x + i] for i in range(tiles_x)] for j in range(tiles_y)]
    widths = [w for w, _ in grid[0]]
    heights = [h for _, h in (row[0] for row in grid)]
    for j, row in enumerate(grid):
        for i, (w, h) in enumerate(row):
            if (w, h) != (widths[i], heights[j]):
                raise MergeError(f"tile (column {i}, row {j}) is {w}x{h}, expected {widths[i]}x{heights[j]} "
                                 "from its row and column: not one border grid")
    width, height = sum(widths), sum(heights)
    x_offsets = np.concatenate([[0], np.cumsum(widths)[:-1]])
    bottoms = np.concatenate([[0], np.cumsum(heights)[:-1]])   # from the bottom
    return width, height, [(int(x_offsets[i]), int(height - bottoms[j] - heights[j]))
                           for j in range(tiles_y) for i in range(tiles_x)]


def merge(tile_paths, tiles_x, tiles_y, output):
    """Write the frame merged from `tile_paths` (see module doc) to `output` (EXR)."""
    if len(tile_paths) != tiles_x * tiles_y:
        raise MergeError(f"expected {tiles_x}x{tiles_y} = {tiles_x * tiles_y} tiles, got {len(tile_paths)}")
    tiles = [read_parts(path) for path in tile_paths]
    first = tiles[0]
    for path, parts in zip(tile_paths, tiles):
        names = [(spec.getattribute("name"), tuple(spec.channelnames), str(spec.format)) for spec, _ in parts]
        if names != [(spec.getattribute("name"), tuple(spec.channelnames), str(spec.format)) for spec, _ in first]:
            raise MergeError(f"'{path}' has other parts or channels than '{tile_paths[0]}'")
    merged_specs, merged_pixels = [], []
    for part, (spec, pixels) in enumerate(first):
        width, height, offsets = layout([(t[part][0].width, t[part][0].height) for t in tiles], tiles_x, tiles_y)
        full = np.zeros((height, width, spec.nchannels), pixels.dtype)
        for (x0, y0), parts in zip(offsets, tiles):
            tile = parts[part][1]
            full[y0:y0 + tile.shape[0], x0:x0 + tile.shape[1]] = tile
        out_spec = oiio.ImageSpec(spec)
        out_spec.width, out_spec.height = width, height
        out_spec.x = out_spec.y = 0
        out_spec.full_x = out_spec.full_y = 0
        out_spec.full_width, out_spec.full_height = width, height
        merged_specs.append(out_spec)
        merged_pixels.append(full)
    write_parts(output, merged_specs, merged_pixels)


def write_parts(path, specs, images):
    """Write subimages under a temporary name, then rename (no half-written frame)."""
    path = os.path.abspath(path)
    tmp = os.path.join(os.path.dirname(path), f".{os.path.basename(path)}.{os.getpid()}.tmp.exr")
    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise MergeError(f"cannot write '{path}': {oiio.geterror()}")
    try:
        if not out.open(tmp, tuple(specs)):
            raise MergeError(f"cannot write '{path}': {out.geterror()}")
        for index, (spec, pixels) in enumerate(zip(specs, images)):
            if index and not out.open(tmp, spec, "AppendSubimage"):
                raise MergeError(f"cannot write '{path}' part {index}: {out.geterror()}")
            if not out.write_image(np.ascontiguousarray(pixels)):
                raise MergeError(f"cannot write '{path}' part {index}: {out.geterror()}")
        out.close()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            out.close()
            os.remove(tmp)


def main(argv=None):
    if argv is None:   # under `blender --python`, the script's arguments follow `--`
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(prog="merge_tiles.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tiles-x", type=int, required=True, help="tiles across")
    parser.add_argument("--tiles-y", type=int, required=True, help="tiles down")
    parser.add_argument("--output", required=True, help="merged EXR")
    parser.add_argument("tiles", nargs="+", help="tile EXRs, bottom row first, left to right")
    args = parser.parse_args(argv)
    try:
        os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
        merge(args.tiles, args.tiles_x, args.tiles_y, args.output)
    except (MergeError, OSError) as exc:
        print(f"merge_tiles: error: {exc}", file=sys.stderr)
        return 1
    print(f"Saved: '{os.path.abspath(args.output)}'")
    return 0


if __name__ == "__main__":
    code = main()
    if code:
        sys.exit(code)
