"""Session: a scene kept ready to render, across renders (docs/DESIGN.md 5).

A session owns what a render builds from the scene and can keep: the Embree scene, the
light sampler and the light-tracing VPL sets. `update(scene, changes)` takes the scene
after an edit with a Changes (vpl_engine/changes.py) and drops only what depends on the
change; `render(settings)` builds what is missing and returns a RenderResult.

What depends on what:
- Embree scene: the triangles (Changes.geometry). Objects being edited (moved, or their
  mesh changed) get an Embree layer of their own (accel.Layer) while they hold at most
  EDITED_SHARE of the triangles: the first edit of an object rebuilds the layer of the
  others without it, each later edit of the same objects rebuilds only their layer
  (dragging an object in the viewport). The unchanged layer is kept while its triangles
  keep their indices: their coordinates are the same by Changes' contract (the objects
  not named in Changes.geometry did not change).
- Light sampler: emitters (lights, emissive materials, the world) and the triangles
  emissive materials sit on.
- Light-tracing VPL sets: everything but the camera (their light paths start at the
  emitters and never meet the camera); they are reused by a render whose settings make
  the same sets (seed, light paths, passes, bounces), so a camera that moves over a static
  scene (an orbit in the viewport, a fly-through animation) re-gathers the same VPLs: no
  flicker and no light tracing. Rejection and Metropolis place VPLs for the camera, so
  theirs are made anew unless keep_vpls keeps those of the first camera (no flicker,
  VPLs placed for another view). Kept sets stay within a share of the memory budget.
"""
import numpy as np

from . import blas, interleave
from .accel import Accel, Layer
from .changes import Changes
from .cutouts import Cutouts
from .light_passes import SPLIT_KEY
from .lights import LightSampler
from .plan import make_plan
from .report import RenderReport, RenderResult
from .settings import Settings

# Kept light-tracing VPL sets use at most this share of the memory budget.
VPL_CACHE_SHARE = 8
# The settings a VPL set depends on, by distribution (rejection and Metropolis sets are
# kept only with keep_vpls: they were placed for the camera of the render that made them).
VPL_SET_SETTINGS = ("distribution", "seed", "num_vpls", "vpl_passes", "max_bounces")
CAMERA_VPL_SET_SETTINGS = VPL_SET_SETTINGS + (
    "max_specular_depth", "camera_points", "relative_contributions", "contribution_floor", "metropolis_floor",
    "metropolis_large_step", "metropolis_tries", "metropolis_step_size", "clamp", "progressive_clamp", "use_vsl",
    "vsl_radius")
# Edited objects get an Embree layer of their own while they hold at most this share of
# the triangles (beyond, one layer of everything is rebuilt as fast and traces faster).
EDITED_SHARE = 0.25


class Session:
    def __init__(self, scene):
        self.scene = scene
        self.report = None      # the RenderReport of the render running or last run
        self._accel = None
        self._kept_layer = None  # Layer of the triangles of the objects not being edited
        self._edited = set()     # names of the objects being edited
        self._edited_prims = None   # their triangles
        self._lights = None
        self._cutouts_of = None   # the scene the accel's cutouts were made for
        self._vpl_sets = {}     # _vpl_key -> VPLSet
        # What was built, for tests and benchmarks: Accels, layers of unedited triangles
        # (accel.Layer), light samplers, VPL sets.
        self.builds = {"accel": 0, "layers": 0, "lights": 0, "vpl_sets": 0}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Free Embree and the worker threads now."""
        self._drop_accel()
        self._kept_layer, self._edited, self._edited_prims = None, set(), None

    def _drop_accel(self):
        if self._accel is not None:
            self._accel.close()
            self._accel, self._cutouts_of = None, None

    def update(self, scene, changes=None):
        """Take `scene`, the session's scene after the edits `changes` describes (all of
        them when None), and drop what depends on them."""
        changes = Changes.all() if changes is None else changes
        if changes.everything or changes.geometry:
            self._relayer(scene, changes)
        if changes.besides_camera:
            self._lights = None
            self._vpl_sets.clear()
        self.scene = scene

    def _relayer(self, scene, changes):
        """Drop the Embree scene, keeping the layer of the triangles no edit touched when
        it still holds `scene`'s own (see the module doc)."""
        edited = set() if changes.everything else self._edited | set(changes.geometry)
        self._drop_accel()
        objects = np.flatnonzero(np.isin(np.asarray(scene.object_names, object), list(edited)))
        in_edited = np.isin(scene.triangle_object, objects)
        if not edited or np.count_nonzero(in_edited) > EDITED_SHARE * len(scene.triangles):
            self.close()
            return
        kept = np.flatnonzero(~in_edited)
        if self._kept_layer is not None and not np.array_equal(self._kept_layer.prims, kept):
            self._kept_layer = None
        if self._kept_layer is None:
            self._kept_layer = Layer(scene.vertices, scene.triangles, kept)
            self.builds["layers"] += 1
        self._edited, self._edited_prims = edited, np.flatnonzero(in_edited)

    # ------------------------------------------------------------------ what renders use
    def accel(self, threads):
        if self._accel is None:
            layers = None if self._kept_layer is None else \
                [self._kept_layer, Layer(self.scene.vertices, self.scene.triangles, self._edited_prims)]
            self._accel = Accel(self.scene.vertices, self.scene.triangles, threads, layers)
            self.builds["accel"] += 1
        else:
            self._accel.use_threads(threads)
        if self._cutouts_of is not self.scene:   # materials decide them: any edit may change them
            self._accel.cutouts, self._cutouts_of = Cutouts.of(self.scene), self.scene
        return self._accel

    def lights(self):
        if self._lights is None:
            self._lights = LightSampler(self.scene)
            self.builds["lights"] += 1
        return self._lights

    def vpl_set(self, settings, pass_index, make):
        """The VPL set of pass `pass_index`: a kept one, or `make()`'s."""
        key = _vpl_key(settings, pass_index)
        if key is None:
            return make()
        vpl_set = self._vpl_sets.get(key)
        if vpl_set is not None:
            self.report.reused["vpl_sets"] = self.report.reused.get("vpl_sets", 0) + 1
            return vpl_set
        vpl_set = make()
        self.builds["vpl_sets"] += 1
        if self.kept_vpl_bytes + vpl_set.nbytes <= settings.memory_budget_mb * (1 << 20) // VPL_CACHE_SHARE:
            self._vpl_sets[key] = vpl_set
        return vpl_set

    @property
    def kept_vpl_bytes(self):
        return sum(s.nbytes for s in self._vpl_sets.values())

    def forget_vpl_set(self, settings, pass_index):
        """Drop a kept set (one that a cancel left incomplete)."""
        self._vpl_sets.pop(_vpl_key(settings, pass_index), None)

    # ------------------------------------------------------------------ rendering
    def render(self, settings=None, progress=None, cancel=None, data_passes=(), mist=None, oidn_folders=()):
        """Render the camera window with `settings` (defaults when None) -> RenderResult,
        with the data passes named in `data_passes` (passes.DATA_PASSES; the Mist pass
        shaped by the passes.Mist `mist`, Blender's defaults when None) besides the light passes.
        With settings.use_denoising, Combined is denoised at the end (denoise.py; the
        OpenImageDenoise library looked for in the folders `oidn_folders`) and the noisy
        one is the Noisy Image pass; the partial images stay noisy.

        `progress(fraction, text, partial)` is called after every work unit (partial: the
        passes so far at the end of a sample, pass or batch, else None); `cancel()` is
        polled between batches: once True the render stops and returns what it has, at
        full brightness. `self.report` is the report being filled in meanwhile. Raises
        ResourceError before any work if the render cannot fit its memory budget."""
        settings = Settings() if settings is None else settings
        with blas.single_threaded():
            if settings.auto_samples or settings.distribution == "AUTO" or settings.time_limit > 0:
                from .auto import AutoRender
                result = AutoRender(self, settings, progress, cancel, data_passes, mist).run()
            else:
                self.report = self.new_report(make_plan(self.scene, settings, self.kept_vpl_bytes, data_passes, mist))
                images = self.render_plan(self.report.plan, settings, progress, cancel)
                images.pop(SPLIT_KEY, None)   # the light passes' parts, for combining rounds
                result = RenderResult(images, self.report)
            if settings.use_denoising:
                from .denoise import finish
                finish(result, data_passes, oidn_folders, settings.thread_count,
                       interleave.subset_count(settings) > 1)
        return result

    def new_report(self, plan):
        """A RenderReport for a render starting now, of `plan`."""
        reused = {"accel": self._accel is not None, "lights": self._lights is not None}
        return RenderReport(plan=plan, warnings=list(self.scene.warnings), reused=reused)

    def render_plan(self, plan, settings, progress=None, cancel=None, shared=None, parts=False, completed=None):
        """Run `plan` (make_plan's, for `settings` with no AUTO in them) -> its passes,
        filling in self.report; `shared`: what the VPL passes share, `parts`: whether the
        passes include the light group passes' components, `completed`: a list that gets
        the stages run to their end (pipeline.Render)."""
        from .pipeline import Render
        return Render(self, settings, plan, self.report, progress, cancel, shared, parts, completed).run()


def _vpl_key(settings, pass_index):
    """What a kept VPL set of this pass is found by, or None for one never kept."""
    if settings.distribution == "LIGHT_TRACING":
        names = VPL_SET_SETTINGS
    elif settings.keep_vpls:
        names = CAMERA_VPL_SET_SETTINGS
    else:
        return None
    return tuple(getattr(settings, name) for name in names) + (pass_index,)


def render(scene, settings=None, progress=None, cancel=None, data_passes=(), mist=None, oidn_folders=()):
    """One render of `scene` in a session of its own -> RenderResult."""
    with Session(scene) as session:
        return session.render(settings, progress, cancel, data_passes, mist, oidn_folders)
