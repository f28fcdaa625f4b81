"""`./vpl-render`: Blender's render command line over the `bpy` module.

    vpl-render [FILE.blend] [-S SCENE] [-E ENGINE] [-o PATH] [-F FORMAT] [-x 0|1]
               [-s START] [-e END] [-j STEP] (-f FRAMES | -a)
               [--scene SCRIPT.py] [--resolution WxH] [--denoise] [-- name=value ...]

The Blender flags mean what they mean for `blender -b` (`-o` with `#` frame padding and
`//` relative to the blend file, `-f 1,3,5..7`, `+N`/`-N` relative to the frame range),
except that the options take effect together rather than in order, the engine defaults
to VPL_RENDER, and without `-f`/`-a` the current frame is rendered. Non-Blender
additions: `--scene` builds the scene with a Python file's `build(scene)` instead of
opening a blend file, `--resolution` overrides the output size, `--denoise` sets
use_denoising (the EXR gets the Noisy Image pass too), and `name=value`
settings after `--` override `scene.vpl` (see vpl_engine.settings.FIELDS).

With neither FILE nor --scene it renders the built-in Cornell box
(examples/cornell_box.py); a built scene without -o is written to
out/<script name>.exr (multilayer, every pass) and out/<script name>.png, or with -F
to out/<script name> in that format. Every failure prints one `vpl-render: error: ...` line and exits 1;
each output file is written under a temporary name and renamed when complete.
"""
import argparse
import os
import sys
import time
import warnings
from pathlib import Path

from tools.devenv import REPO, load_addon, load_scene_script

PROG = "vpl-render"
CORNELL_BOX = REPO / "examples" / "cornell_box.py"
# (extension, format, colour depth) of a built scene's outputs: float EXR, 8-bit PNG.
DEFAULT_OUTPUTS = ((".exr", "OPEN_EXR_MULTILAYER", "32"), (".png", "PNG", "8"))


class CLIError(Exception):
    """A failure the user can act on; its message is printed as one line."""


class Parser(argparse.ArgumentParser):
    def error(self, message):
        raise CLIError(message)


def make_parser():
    p = Parser(prog=PROG, description="Render a .blend file (or the built-in Cornell box) with VPL Render.",
               epilog="Engine settings follow `--` as name=value, e.g. `-- num_vpls=4096 clamp=0.1`.")
    p.add_argument("file", nargs="?", metavar="FILE", help="blend file to render")
    p.add_argument("-S", dest="scene_name", metavar="NAME", help="scene to render (default: the active one)")
    p.add_argument("-E", dest="engine", default="VPL_RENDER", metavar="ENGINE",
                   help="render engine (default VPL_RENDER)")
    p.add_argument("-o", dest="output", metavar="PATH",
                   help="output path: '#' is the frame number, '//' the blend file's folder")
    p.add_argument("-F", dest="format", metavar="FORMAT",
                   help="image format: OPEN_EXR, OPEN_EXR_MULTILAYER, PNG, TIFF, JPEG, ...")
    p.add_argument("-x", dest="extension", type=int, choices=(0, 1), help="add the file extension (1) or not (0)")
    p.add_argument("-f", dest="frames", metavar="FRAMES", help="frames to render: 1 / 1,3,5..7 / +N / -N")
    p.add_argument("-s", dest="start", type=int, metavar="N", help="first frame of the animation range")
    p.add_argument("-e", dest="end", type=int, metavar="N", help="last frame of the animation range")
    p.add_argument("-j", dest="step", type=int, metavar="N", help="frame step of the animation range")
    p.add_argument("-a", dest="animation", action="store_true", help="render the animation range")
    p.add_argument("--scene", dest="script", metavar="SCRIPT.py",
                   help="build the scene with the script's build(scene) instead of opening FILE (not in Blender)")
    p.add_argument("--resolution", metavar="WxH", help="output resolution in pixels (not in Blender)")
    p.add_argument("--denoise", action="store_true",
                   help="denoise Combined (use_denoising=1); the noisy one is the Noisy Image pass (not in Blender)")
    return p


def split_settings(argv):
    """Blender-style flags before `--`, engine settings after it."""
    if "--" in argv:
        i = argv.index("--")
        return argv[:i], argv[i + 1:]
    return argv, []


def parse_frames(text, scene):
    """Blender's -f syntax against the scene's frame range."""
    def frame(token):
        try:
            if token.startswith("+"):
                return scene.frame_start + int(token[1:])
            if token.startswith("-"):
                return scene.frame_end - int(token[1:])
            return int(token)
        except ValueError:
            raise CLIError(f"argument -f: invalid frame '{token}'") from None

    frames = []
    for token in text.split(","):
        first, sep, last = token.partition("..")
        if sep:
            a, b = frame(first), frame(last)
            frames.extend(range(a, b + 1) if a <= b else range(a, b - 1, -1))
        else:
            frames.append(frame(token))
    return frames


def parse_resolution(text):
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and int(w) > 0 and int(h) > 0):
        raise CLIError(f"argument --resolution: expected WxH, e.g. 64x64, got '{text}'")
    return int(w), int(h)


def engine_settings(pairs, settings_cls):
    """{name: value} for the `--` settings, validated by the core (SettingsError -> CLIError)."""
    overrides = {}
    for pair in pairs:
        try:
            settings = settings_cls.from_strings([pair])
        except ValueError as exc:
            raise CLIError(str(exc)) from None
        name = pair.partition("=")[0].strip().lstrip("-").replace("-", "_")
        overrides[name] = getattr(settings, name)
    return overrides


def run_script(path, scene):
    path = Path(path)
    if not path.is_file():
        raise CLIError(f"cannot open scene script '{path}': no such file")
    module = load_scene_script(path)
    if not hasattr(module, "build"):
        raise CLIError(f"scene script '{path}' has no build(scene) function")
    module.build(scene)


def load_scene(bpy, args):
    if args.file and args.script:
        raise CLIError("give either FILE or --scene, not both")
    if args.file:
        path = Path(args.file)
        if not path.is_file():
            raise CLIError(f"cannot open '{args.file}': no such file")
        try:
            bpy.ops.wm.open_mainfile(filepath=str(path.resolve()))
        except RuntimeError as exc:
            raise CLIError(f"cannot open '{args.file}': {report_text(exc)}") from None
    else:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        run_script(args.script or CORNELL_BOX, bpy.context.scene)
    if args.scene_name:
        scene = bpy.data.scenes.get(args.scene_name)
        if scene is None:
            raise CLIError(f"no scene '{args.scene_name}' (scenes: {', '.join(s.name for s in bpy.data.scenes)})")
        return scene
    return bpy.context.scene


def report_text(exc):
    """The first report line of a failed operator, without Blender's 'Error: ' prefix."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = lines[0] if lines else type(exc).__name__
    return text.removeprefix("Error: ")


def set_format(image_settings, file_format):
    multilayer = file_format == "OPEN_EXR_MULTILAYER"
    if hasattr(image_settings, "media_type"):   # Blender 5: multilayer is a media type
        image_settings.media_type = "MULTI_LAYER_IMAGE" if multilayer else "IMAGE"
    try:
        image_settings.file_format = file_format
    except TypeError:
        formats = [i.identifier for i in image_settings.bl_rna.properties["file_format"].enum_items]
        if "OPEN_EXR_MULTILAYER" not in formats:
            formats.append("OPEN_EXR_MULTILAYER")
        raise CLIError(f"argument -F: unknown format '{file_format}' (choose from {', '.join(formats)})") from None


def configure(scene, args, overrides):
    render = scene.render
    try:
        render.engine = args.engine
    except TypeError as exc:
        available = str(exc).partition("not found in ")[2].strip("()").replace("'", "")
        raise CLIError(f"unknown render engine '{args.engine}'" + (f" (available: {available})" if available else "")) from None
    if args.resolution:
        render.resolution_x, render.resolution_y = parse_resolution(args.resolution)
        render.resolution_percentage = 100
    if args.format:
        set_format(render.image_settings, args.format.upper())
    if args.extension is not None:
        render.use_file_extension = bool(args.extension)
    if args.output:
        output = args.output
        render.filepath = output if output.startswith("//") else os.path.abspath(output) + (
            os.sep if output.endswith(("/", os.sep)) else "")
    for name in ("start", "end", "step"):
        value = getattr(args, name)
        if value is not None:
            setattr(scene, "frame_" + name, value)
    if args.denoise:
        scene.vpl.use_denoising = True
    for name, value in overrides.items():
        setattr(scene.vpl, name, value)


def frames_to_render(scene, args):
    if args.animation:
        return list(range(scene.frame_start, scene.frame_end + 1, scene.frame_step))
    if args.frames:
        return parse_frames(args.frames, scene)
    return [scene.frame_current]


def outputs_for(scene, args, frames):
    """{frame: [(final path, (format, colour depth) or None for the scene's own)]}."""
    if args.file or args.output:
        return {frame: [(os.path.abspath(scene.render.frame_path(frame=frame)), None)] for frame in frames}
    # A built scene without -o: out/<script name>.exr (multilayer) and .png, or the -F format.
    stem = Path(args.script or CORNELL_BOX).stem
    outputs = [(scene.render.file_extension, None)] if args.format else \
        [(ext, (fmt, depth)) for ext, fmt, depth in DEFAULT_OUTPUTS]
    plan = {}
    for frame in frames:
        name = stem if len(frames) == 1 else f"{stem}_{frame:04d}"
        plan[frame] = [(os.path.abspath(os.path.join("out", name + ext)), image_format)
                       for ext, image_format in outputs]
    return plan


def save_atomically(bpy, scene, path, image_format):
    """Write the render result to `path` via a temporary name in the same folder."""
    folder = os.path.dirname(path)
    tmp = os.path.join(folder, f".{os.path.basename(path)}.{os.getpid()}.tmp")
    if image_format:
        set_format(scene.render.image_settings, image_format[0])
        scene.render.image_settings.color_depth = image_format[1]
    try:
        bpy.data.images["Render Result"].save_render(tmp, scene=scene)
        os.replace(tmp, path)
    except (RuntimeError, OSError) as exc:
        raise CLIError(f"cannot write '{path}': {report_text(exc)}") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def ensure_folders(paths):
    for path in paths:
        folder = os.path.dirname(path)
        try:
            os.makedirs(folder, exist_ok=True)
        except FileExistsError:
            raise CLIError(f"cannot create output folder '{folder}': a file has that name") from None
        except OSError as exc:
            raise CLIError(f"cannot create output folder '{folder}': {exc.strerror}") from None
        if not os.access(folder, os.W_OK):
            raise CLIError(f"cannot write to output folder '{folder}'")


def render_frames(bpy, scene, args):
    plan = outputs_for(scene, args, frames_to_render(scene, args))
    ensure_folders(path for outputs in plan.values() for path, _ in outputs)

    current = {"frame": None, "start": 0.0}

    def print_stats(*stats):
        text = next((s for s in stats if isinstance(s, str) and s), None)
        if text:
            print(f"Fra:{current['frame']} | {time.monotonic() - current['start']:6.2f}s | {text}", flush=True)

    bpy.app.handlers.render_stats.append(print_stats)
    try:
        for frame, outputs in plan.items():
            current.update(frame=frame, start=time.monotonic())
            scene.frame_set(frame)
            try:
                bpy.ops.render.render(write_still=False, scene=scene.name)
            except RuntimeError as exc:
                raise CLIError(f"frame {frame}: {report_text(exc)}") from None
            for path, image_format in outputs:
                save_atomically(bpy, scene, path, image_format)
                print(f"Fra:{frame} | {time.monotonic() - current['start']:6.2f}s | Saved: '{path}'", flush=True)
    finally:
        bpy.app.handlers.render_stats.remove(print_stats)


def warning_to_stdout(message, category, filename, lineno, file=None, line=None):
    """Python warnings are log lines: stderr carries only the one error line."""
    print(warnings.formatwarning(message, category, filename, lineno, line).rstrip(), flush=True)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    warnings.showwarning = warning_to_stdout
    try:
        flags, setting_pairs = split_settings(argv)
        args = make_parser().parse_args(flags)
        if args.resolution:
            parse_resolution(args.resolution)
        import bpy   # after parsing: `--help` and flag errors need no Blender start-up
        addon = load_addon()
        overrides = engine_settings(setting_pairs, addon.vpl_engine.Settings)
        scene = load_scene(bpy, args)
        configure(scene, args, overrides)
        render_frames(bpy, scene, args)
    except CLIError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - e.g. a failing scene script: still one line, no traceback
        print(f"{PROG}: error: {type(exc).__name__}: {report_text(exc)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
