"""Viewport rendered mode: a progressive preview of the 3D view that restarts on edits.

The engine's view_update (main thread) exports what changed with the viewport's
SceneExporter, view_draw reads the view's matrices; both hand them to a ViewportRender,
which restarts its job when the scene, the settings or the view really changed. A job
renders a short schedule of steps on a background thread, coarse and cheap first, the
last one at the region's resolution with the scene's own settings, so the view answers
at once and then refines. All jobs of a view share one core Session: an orbit or a zoom
changes only the camera, so it keeps the Embree scene, the light sampler and the
light-tracing VPL sets; an edit drops only what depends on it. One job uses the session
at a time (a job waits for the one it replaced to stop). The core never touches bpy, so
it is safe off the main thread; the exporter runs on the main thread only.
"""
import copy
import dataclasses
import math
import threading

import numpy as np

from .export.incremental import SceneExporter
from .vpl_engine import Camera, Changes, Session
from .vpl_engine.passes import COMBINED

# (resolution divisor, upper bounds for the step's settings); the last step, divisor 1
# and no bounds, is the scene's own settings at the region's resolution.
STEPS = (
    (8, dict(aa_samples=1, emission_samples=1, num_vpls=64, vpl_passes=1, max_bounces=1, local_per_pixel=1)),
    (4, dict(aa_samples=1, emission_samples=1, num_vpls=256, vpl_passes=1, max_bounces=2, local_per_pixel=1)),
    (2, dict(aa_samples=2, num_vpls=1024, vpl_passes=2)),
    (1, {}),
)

# A coarse step skips the automatic distribution's pilot.
COARSE_DISTRIBUTION = {"AUTO": "LIGHT_TRACING"}


@dataclasses.dataclass(frozen=True)
class View:
    """What the 3D view shows: RegionView3D's matrices and the region's size in pixels."""
    view_matrix: tuple          # world -> view (rigid), 4x4 nested tuples
    window_matrix: tuple        # view -> NDC, OpenGL convention as calc_matrix_camera
    is_perspective: bool
    width: int
    height: int

    @classmethod
    def of(cls, region, region_data):
        return cls(tuple(map(tuple, region_data.view_matrix)), tuple(map(tuple, region_data.window_matrix)),
                   bool(region_data.is_perspective), int(region.width), int(region.height))

    def camera(self, width=None, height=None):
        return viewport_camera(self.view_matrix, self.window_matrix, width or self.width, height or self.height,
                               self.is_perspective)


def viewport_camera(view_matrix, window_matrix, width, height, is_perspective):
    """A core Camera seeing what a 3D view with these matrices shows, at width x height.

    The clip range is read back from the projection. An orthographic view clips from
    behind its view point (negative near plane); the camera then moves back along its
    axis to make the near distance 0, which leaves an orthographic image unchanged."""
    world_from_camera = np.linalg.inv(np.asarray(view_matrix, np.float64))
    world_from_camera[:3, :3] /= np.linalg.norm(world_from_camera[:3, :3], axis=0)
    projection = np.array(window_matrix, np.float64)
    p22, p23 = projection[2, 2], projection[2, 3]
    if is_perspective:
        clip_start, clip_end = p23 / (p22 - 1.0), p23 / (p22 + 1.0)
    else:
        clip_start, clip_end = (p23 + 1.0) / p22, (p23 - 1.0) / p22
        if clip_start < 0:
            back = -clip_start
            world_from_camera[:3, 3] += world_from_camera[:3, 2] * back
            projection[2, 3] += p22 * back
            clip_start, clip_end = 0.0, clip_end + back
    return Camera(world_from_camera=world_from_camera, projection=projection, width=width, height=height,
                  orthographic=not is_perspective, clip_start=clip_start, clip_end=clip_end)


def plan_steps(settings, width, height):
    """[(width, height, Settings)] of the progressive schedule for a width x height view:
    resolutions at least 1 pixel, distinct, coarse first, the scene's settings last."""
    plan = []
    for divisor, bounds in STEPS:
        size = (max(1, math.ceil(width / divisor)), max(1, math.ceil(height / divisor)))
        cheaper = {name: min(getattr(settings, name), bound) for name, bound in bounds.items()}
        if bounds:   # a coarse step renders its counts as set, at once
            cheaper.update(auto_samples=False, time_limit=0.0, distribution=COARSE_DISTRIBUTION.get(
                settings.distribution, settings.distribution))
        step_settings = dataclasses.replace(settings, use_denoising=False, **cheaper)   # final renders only
        if plan and plan[-1][:2] == size:
            plan.pop()      # a tiny view: the finer step replaces the one of the same size
        plan.append((*size, step_settings))
    return plan


def shows_partial(report):
    """Whether a partial image of a step (its RenderReport so far) may replace the
    previous step's finished one: not before it has its first global pass (direct light
    alone would flash darker)."""
    return not report.plan.runs("global") or report.vpls_done > 0


class ViewportJob(threading.Thread):
    """Renders the planned steps of one scene and view in `session` (after applying
    `changes` to it, once the job it replaced, `previous`, has stopped); `latest()` is
    the newest image."""

    def __init__(self, session, scene, changes, settings, view, previous=None):
        super().__init__(name="VPL viewport", daemon=True)
        self.session, self.scene, self.changes, self.view, self.previous = session, scene, changes, view, previous
        self.steps = plan_steps(settings, view.width, view.height)
        self.stopping = threading.Event()
        self.lock = threading.Lock()
        self.image, self.version = None, 0
        self.status, self.error = "", None
        self.finished = threading.Event()

    def stop(self):
        self.stopping.set()

    def latest(self):
        """(version, (H, W, 4) float32 Combined, rows top-down) or (0, None) before the first."""
        with self.lock:
            return self.version, self.image

    def publish(self, passes):
        with self.lock:
            self.image = passes[COMBINED]
            self.version += 1

    def run(self):
        try:
            if self.previous is not None:
                self.previous.finished.wait()
                self.previous = None
            changes = self.changes
            for number, (width, height, settings) in enumerate(self.steps, 1):
                scene = copy.copy(self.scene)   # no re-validation: only the camera differs
                scene.camera = self.view.camera(width, height)
                # Applied even by a job stopped before it renders: the next job's changes
                # are only those since this one's.
                self.session.update(scene, changes | Changes(camera=True))
                changes = Changes()
                if self.stopping.is_set():
                    return

                def progress(fraction, text, partial, number=number):
                    self.status = f"Step {number}/{len(self.steps)} ({width}x{height}): {text}"
                    if partial is not None and shows_partial(self.session.report):
                        self.publish(partial)

                passes = self.session.render(settings, progress, self.stopping.is_set).passes
                if self.stopping.is_set():
                    return
                self.publish(passes)
            self.status = f"Done ({self.steps[-1][0]}x{self.steps[-1][1]})"
        except Exception as exc:  # noqa: BLE001 - shown in the viewport's status, Blender keeps running
            self.error = exc
        finally:
            self.finished.set()


class ViewportRender:
    """The render behind one 3D view: its exporter and session, and the current job,
    restarted when its inputs change."""

    def __init__(self):
        self.exporter = SceneExporter()
        self.session = None
        self.scene = self.settings = self.view = None
        self.pending = Changes()   # changes of the scene no job has taken yet
        self.job = None

    def update(self, scene=None, changes=None, settings=None, view=None):
        """Take new inputs (None keeps the current one; a new scene comes with its
        Changes, the camera aside: the view is compared on its own); restart if any
        changed. -> restarted?"""
        changed = False
        if scene is not None:
            changes = Changes.all() if changes is None or self.scene is None else changes
            self.scene = scene
            # The exported camera is the view's at export time: jobs put the view's own in.
            if changes.besides_camera:
                self.pending = self.pending | changes
                changed = True
        for name, value in (("settings", settings), ("view", view)):
            if value is not None and value != getattr(self, name):
                setattr(self, name, value)
                changed = True
        if not changed or None in (self.scene, self.settings, self.view):
            return False
        self.stop()
        if self.session is None:
            self.session = Session(self.scene)
        self.job = ViewportJob(self.session, self.scene, self.pending, self.settings, self.view, previous=self.job)
        self.pending = Changes()
        self.job.start()
        return True

    @property
    def busy(self):
        return self.job is not None and not self.job.finished.is_set()

    def stop(self):
        """Ask the running job to stop; it ends within one batch of the core."""
        if self.job is not None:
            self.job.stop()
