"""The Blender render engine: export the depsgraph, run the core, hand the passes back.

Blender calls update_render_passes() then render() once per frame and view layer, on a
fresh instance unless Render > Performance > Persistent Data is on: then it keeps the
instance, and with it the engine's SceneExporter and core Session, across frames and
renders, so a frame re-exports only what changed (depsgraph.updates) and the core keeps
its Embree scene, light sampler and light-tracing VPL sets where nothing they depend on
changed (vpl_engine/session.py). Everything that can go wrong inside render() ends as
one ERROR report (which makes `bpy.ops.render.render` and `blender -b` fail), never as a
traceback.

During a render the progress bar, a stats line (stage, VPLs, acceptance, rays/s, time
left) and the memory the render added to the process are updated at every report of the
core, and its partial images refine the Render window. Material previews use cheap
settings (properties.MATERIAL_PREVIEW). Viewport rendered mode is viewport.py's.
"""
import dataclasses
import os
import sys
import time
import traceback

import numpy as np
import bpy

from . import viewport
from .export.incremental import SceneExporter
from .properties import MATERIAL_PREVIEW, to_settings
from .vpl_engine import SceneError, Session, SettingsError
from .vpl_engine.passes import PASSES, Mist, light_group_passes, light_groups_among


@dataclasses.dataclass
class LastRender:
    """The last final render, for the operators (Show VPLs): the Blender scene's name,
    the core's RenderReport (its vpl_set) and the scene's radius."""
    scene: str
    report: object
    radius: float


# The LastRender of this Blender session, or None before the first final render.
last_render = None


def one_line(exc):
    """The message a user sees for an exception: our own errors as they are, others typed."""
    text = str(exc).strip().splitlines()
    text = text[0] if text else ""
    if isinstance(exc, (SceneError, SettingsError)):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def write_passes(layer, images):
    """Copy the core's top-down arrays (RGBA, or a data pass's own channels, the light
    group passes' RGB) into a render layer (rows bottom-up)."""
    for spec in PASSES + light_group_passes(light_groups_among(images)):
        image = images.get(spec.name)
        target = layer.passes.find_by_name(spec.name, "")
        if image is None or target is None:
            continue
        pixels = np.ascontiguousarray(image[::-1, :, :spec.channels], dtype=np.float32)
        target.rect.foreach_set(pixels.reshape(-1))


def flag_owner(view_layer, flag):
    """(the struct holding a data pass's `flag`, its property name); (None, None) where it
    is missing (view_layer.cycles without the Cycles add-on)."""
    *path, name = flag.split(".")
    owner = view_layer
    for attribute in path:
        owner = getattr(owner, attribute, None)
    return (owner, name) if owner is not None and hasattr(owner, name) else (None, None)


def enabled_passes(scene, view_layer):
    """The passes Blender gets for `view_layer` of `scene`: the light passes, the data
    passes whose View Layer > Passes flag is on (Cycles' flags), those of the settings on
    (Noisy Image with Denoise) and one per light group of the view layer."""
    def on(flag):
        owner, name = flag_owner(view_layer, flag)
        return owner is not None and getattr(owner, name)
    return [spec for spec in PASSES if (on(spec.view_layer_flag) if spec.is_data else
                                        spec.setting is None or getattr(scene.vpl, spec.setting))] + \
        list(light_group_passes(group.name for group in view_layer.lightgroups))


def oidn_folders():
    """Where Blender keeps its OpenImageDenoise library: `lib/` beside the version folder
    (Linux, macOS's Contents/Resources, the bpy module), `blender.shared/` (Windows), or
    beside the binary."""
    top = os.path.dirname(bpy.utils.resource_path('LOCAL'))
    folders = [os.path.join(top, "lib"), os.path.join(top, "blender.shared")]
    if bpy.app.binary_path:
        folders.append(os.path.dirname(bpy.app.binary_path))
    return folders


def world_mist(scene):
    """The passes.Mist of the scene's World > Mist Pass (Blender's defaults without a world)."""
    if scene.world is None:
        return Mist()
    mist = scene.world.mist_settings
    return Mist(start=mist.start, depth=mist.depth, falloff=mist.falloff)


def duration(seconds):
    """'42s', '3m 05s', '1h 02m' for the stats line."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m {seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h {minutes:02d}m"


def stats_line(text, report, fraction, elapsed):
    """The stats line of a render: the core's stage text, then from its RenderReport (or
    None) VPLs done / total, the distribution's acceptance (when it reports one and the
    text lacks it), the lightcut gathers' mean cut size and rays/s, then the time left
    (extrapolated from the fraction done)."""
    parts = [text] if text else []
    if report is not None:
        distribution = report.distribution_summary()
        if distribution and distribution not in text:
            parts.append(distribution)
        if report.vpls_total:
            parts.append(f"VPLs {report.vpls_done:,}/{report.vpls_total:,}")
        if report.cut_points:
            parts.append(report.cut_summary())
        if report.rays and elapsed > 0:
            parts.append(f"{report.rays / elapsed / 1e6:.2f} M rays/s")
    if 0 < fraction < 1 and elapsed > 0:
        parts.append(f"{duration(elapsed * (1 - fraction) / fraction)} left")
    return " | ".join(parts)


def process_memory():
    """Resident memory of this process in bytes, or None where it cannot be read."""
    try:
        if sys.platform.startswith("linux"):
            with open("/proc/self/statm") as statm:
                return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        if sys.platform == "win32":
            import ctypes
            from ctypes import wintypes

            class Counters(ctypes.Structure):
                _fields_ = [("cb", wintypes.DWORD), ("PageFaultCount", wintypes.DWORD)] + [
                    (name, ctypes.c_size_t) for name in (
                        "PeakWorkingSetSize", "WorkingSetSize", "QuotaPeakPagedPoolUsage", "QuotaPagedPoolUsage",
                        "QuotaPeakNonPagedPoolUsage", "QuotaNonPagedPoolUsage", "PagefileUsage", "PeakPagefileUsage")]
            counters = Counters(cb=ctypes.sizeof(Counters))
            process = ctypes.windll.kernel32.GetCurrentProcess()
            if ctypes.windll.psapi.GetProcessMemoryInfo(process, ctypes.byref(counters), counters.cb):
                return counters.WorkingSetSize
            return None
        import resource   # macOS: the peak is what getrusage offers (bytes there)
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    except (OSError, ValueError, AttributeError, ImportError):
        return None


class Feedback:
    """The core's progress callback for one render: progress bar, stats line (from the
    session's live report), memory (what the render added to the process since it
    began) and the progressive image."""

    def __init__(self, engine, session=None, clock=time.monotonic):
        self.engine, self.session, self.clock = engine, session, clock
        self.start = clock()
        self.memory_at_start = process_memory()
        self.peak_mb = 0.0
        self.result = self.layer = None   # set once the render result exists

    def stage(self, text):
        self.engine.update_stats("", text)

    def __call__(self, fraction, text, partial):
        engine = self.engine
        engine.update_progress(fraction)
        report = self.session.report if self.session is not None else None
        engine.update_stats("", stats_line(text, report, fraction, self.clock() - self.start))
        self.update_memory()
        if partial is not None and self.layer is not None:
            write_passes(self.layer, partial)
            engine.update_result(self.result)

    def update_memory(self):
        now = process_memory()
        if now is None or self.memory_at_start is None:
            return
        used_mb = max(0.0, (now - self.memory_at_start) / (1 << 20))
        self.peak_mb = max(self.peak_mb, used_mb)
        self.engine.update_memory_stats(memory_used=used_mb, memory_peak=self.peak_mb)


def preview_settings(settings):
    """The settings of a material / light preview: the scene's, made cheap."""
    return dataclasses.replace(settings, **MATERIAL_PREVIEW)


class VPLRenderEngine(bpy.types.RenderEngine):
    bl_idname = "VPL_RENDER"
    bl_label = "VPL"
    bl_use_shading_nodes_custom = False
    bl_use_postprocess = True
    bl_use_preview = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.viewport = None
        self.texture = self.texture_key = None
        # Kept across the renders of this instance with Persistent Data, else per render.
        self.exporter = self.session = None

    def __del__(self):
        # Blender frees the engine when the view leaves rendered mode (stop its job) and
        # at the end of a render with Persistent Data (free Embree now).
        try:
            viewport_render, session = self.viewport, self.session
        except (AttributeError, ReferenceError):   # never initialised, or the RNA side is gone
            return
        if viewport_render is not None:
            viewport_render.stop()
        if session is not None:
            session.close()

    def update_render_passes(self, scene=None, renderlayer=None):
        for spec in enabled_passes(scene, renderlayer):
            self.register_pass(scene, renderlayer, spec.name, spec.channels, spec.chanid, spec.kind)

    # ------------------------------------------------------------------ final and preview renders
    def render(self, depsgraph):
        global last_render
        result = None
        persistent = depsgraph.scene.render.use_persistent_data and not self.is_preview
        try:
            settings = to_settings(depsgraph.scene.vpl)
            if self.is_preview:
                settings = preview_settings(settings)
            feedback = Feedback(self)
            feedback.stage("Exporting scene")
            session = self.export(depsgraph)
            if self.test_break():   # cancelled during export
                return
            feedback.session = session
            reported = set()
            self.report_warnings(session.scene.warnings, reported)
            # Blender's render result covers the border region only: the whole window at (0, 0).
            width, height = session.scene.camera.window_size
            result = self.begin_result(0, 0, width, height, layer=depsgraph.view_layer.name)
            feedback.result, feedback.layer = result, result.layers[0]
            data_passes = () if self.is_preview else \
                tuple(spec.name for spec in enabled_passes(depsgraph.scene, depsgraph.view_layer) if spec.is_data)
            rendered = session.render(settings, None if self.is_preview else feedback, self.test_break,
                                      data_passes, world_mist(depsgraph.scene), oidn_folders())
            write_passes(result.layers[0], rendered.passes)
            self.report_warnings(rendered.report.warnings, reported)
            if not self.is_preview:   # what ran and what it took, for the console and farm logs
                self.update_stats("", f"Done: {rendered.report.plan.describe()} | {rendered.report.stage_times()}")
                last_render = LastRender(depsgraph.scene.name, rendered.report, session.scene.radius)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a report, Blender keeps running
            if bpy.app.debug:
                traceback.print_exc()
            message = one_line(exc)
            self.report({'ERROR'}, message)
            self.error_set(message)
            self.forget()   # what failed may have left the exporter or the session half updated
        finally:
            if result is not None:
                self.end_result(result)
            if not persistent:
                self.forget()

    def export(self, depsgraph):
        """The session of the depsgraph's scene: this instance's own, updated with what
        changed since its last render, or a new one."""
        if self.exporter is None:
            self.exporter = SceneExporter()
        scene, changes = self.exporter.export(depsgraph, cancel=self.test_break)
        if self.session is None:
            self.session = Session(scene)
        else:
            self.session.update(scene, changes)
        return self.session

    def forget(self):
        """Drop the exporter's caches and the session (Embree freed now)."""
        if self.session is not None:
            self.session.close()
        self.exporter = self.session = None

    def report_warnings(self, warnings, reported):
        """One WARNING report per distinct message (the core repeats the scene's); none
        for previews, whose scene is Blender's own."""
        if self.is_preview:
            return
        for warning in warnings:
            if warning not in reported:
                reported.add(warning)
                self.report({'WARNING'}, warning)

    # ------------------------------------------------------------------ viewport rendered mode
    def view_update(self, context, depsgraph):
        if self.viewport is None:
            self.viewport = viewport.ViewportRender()
        try:
            view = viewport.View.of(context.region, context.region_data)
            scene, changes = self.viewport.exporter.export(depsgraph, camera=view.camera())
            self.viewport.update(scene=scene, changes=changes, settings=to_settings(depsgraph.scene.vpl), view=view)
        except Exception as exc:  # noqa: BLE001 - shown in the viewport, the previous image stays
            self.update_stats("", one_line(exc))

    def view_draw(self, context, depsgraph):
        if self.viewport is None:
            return
        self.viewport.update(view=viewport.View.of(context.region, context.region_data))
        job = self.viewport.job
        if job is None:
            return
        version, image = job.latest()
        if image is not None and (job, version) != self.texture_key:
            self.texture = self.upload(image)
            self.texture_key = (job, version)
        if self.texture is not None:
            self.draw_texture(depsgraph.scene, context.region)
        self.update_stats("", one_line(job.error) if job.error is not None else job.status)
        if self.viewport.busy:
            self.tag_redraw()

    @staticmethod
    def upload(image):
        import gpu
        height, width = image.shape[:2]
        pixels = np.ascontiguousarray(image[::-1], np.float32).reshape(-1)   # GPU rows are bottom-up
        return gpu.types.GPUTexture((width, height), format='RGBA16F',
                                    data=gpu.types.Buffer('FLOAT', pixels.size, pixels))

    def draw_texture(self, scene, region):
        """The image stretched over the region, through the scene's colour management."""
        import gpu
        from gpu_extras.presets import draw_texture_2d
        gpu.state.blend_set('ALPHA_PREMULT')
        self.bind_display_space_shader(scene)
        draw_texture_2d(self.texture, (0, 0), region.width, region.height)
        self.unbind_display_space_shader()
        gpu.state.blend_set('NONE')


def register():
    bpy.utils.register_class(VPLRenderEngine)


def unregister():
    bpy.utils.unregister_class(VPLRenderEngine)
