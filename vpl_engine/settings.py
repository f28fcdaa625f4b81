"""Render settings of the core: one dataclass, its defaults and its validation.

`properties.py` builds it from `scene.vpl`, the CLI from `--` flags; both read the
defaults, limits and descriptions from FIELDS so there is one place for each fact.
"""
from dataclasses import dataclass, fields
import os


class SettingsError(ValueError):
    """A setting is out of range; the message names it."""


# AUTO: the plan picks one of the others from a pilot (auto.py).
DISTRIBUTIONS = ("AUTO", "LIGHT_TRACING", "REJECTION", "METROPOLIS")
LOCAL_METHODS = ("TILES", "KOLLIG_KELLER")
PIXEL_FILTERS = ("BLACKMAN_HARRIS", "BOX")
GLOBAL_METHODS = ("ALL", "TILED_STOCHASTIC_LIGHTCUTS", "STOCHASTIC_LIGHTCUTS", "LIGHTCUTS")


@dataclass(frozen=True)
class Field:
    default: object
    minimum: object = None
    maximum: object = None
    description: str = ""
    choices: tuple = ()


# interleave_size 0 with Denoise: on the Cornell box at 160 px and 5 s the denoised
# FLIP falls from 0.134 to 0.09 with it, rel-MSE from 0.0022 to 0.0017 (docs/ALGORITHMS.md 23).
DENOISED_INTERLEAVE = 4

# name -> Field. Order is the UI order.
FIELDS = {
    "noise_threshold": Field(0.03, 0.0, 1.0, "Automatic samples: stop once the estimated relative RMS error of the image is below this (as Cycles' Noise Threshold; Cycles' default 0.01 stops the Cornell box at 0.033 of it); 0 renders until the time limit"),
    "time_limit": Field(0.0, 0.0, 86400.0, "Stop the render after this many seconds (as Cycles' Time Limit); 0 = no limit"),
    "auto_samples": Field(True, description="Automatic samples: a short pilot measures each component's noise and cost, then the render refines in rounds with the camera samples, light paths and local VPL batches split where they lower the error most, until the noise threshold or the time limit; off, the counts below are rendered as set"),
    "aa_samples": Field(4, 1, 4096, "Jittered camera samples per pixel"),
    "direct_samples": Field(1, 1, 1024, "Light samples per camera sample for direct light (multiple importance sampled with BSDF sampling)"),
    "emission_samples": Field(16, 0, 65536, "Camera rays per pixel (at least the AA samples) that collect the emitters and background seen directly: an emitter's outline needs many more samples than its shading, and these rays cost no shading (lights seen through mirrors and glass stay with the AA samples); 0 leaves it to the AA samples"),
    "pixel_filter": Field("BLACKMAN_HARRIS", description="Pixel filter the camera samples are drawn from, as Cycles' Film > Pixel Filter: Blackman-Harris (Cycles' default) or a 1-pixel box", choices=PIXEL_FILTERS),
    "filter_width": Field(1.5, 0.01, 10.0, "Blackman-Harris filter width in pixels, as Cycles' Film > Pixel Filter > Width"),
    "global_samples": Field(0, 0, 4096, "AA samples per pixel (the first ones) at which the global VPL component is gathered; 0 gathers at every AA sample. Global light is smooth: fewer samples save most of the gather time while direct light and edges still get every AA sample"),
    "max_bounces": Field(4, 0, 64, "Maximum number of diffuse/glossy bounces, as Cycles' Max Bounces: 0 renders direct light only"),
    "max_specular_depth": Field(8, 0, 64, "Mirror and glass bounces followed from the camera before a path is shaded"),
    "distribution": Field("AUTO", description="How VPLs are placed: chosen by a pilot (rejection where it predicts a far lower variance than light tracing, as in a room lit through a door; light tracing otherwise), light tracing, rejection sampling towards the camera, or Metropolis Instant Radiosity", choices=DISTRIBUTIONS),
    "num_vpls": Field(1024, 0, 10_000_000, "Number of light paths traced to create VPLs (global component)"),
    "vpl_passes": Field(4, 1, 4096, "VPL sets rendered one after another; the image refines after each"),
    "interleave_passes": Field(False, description="Gather each VPL pass at one AA sample in turn (pass k at sample k mod the gathering samples) instead of at all of them (interleaved sampling): with as many passes as AA samples, edges get every AA sample while each pixel still gathers every VPL only once"),
    "camera_points": Field(256, 1, 65536, "Rejection and Metropolis: camera points (primary hits of random pixels) at which each VPL's contribution to the image is estimated"),
    "relative_contributions": Field(True, description="Rejection and Metropolis: measure each VPL's contribution relative to the brightness of the pixels it lights (estimated by the pilot), so dim parts of the image get their share of VPLs; off, absolute contributions"),
    "contribution_floor": Field(0.02, 0.001, 1.0, "Rejection: the least acceptance probability of any candidate VPL (added to Phi_i / Phi_v), so light the camera points miss is still sampled and the image stays unbiased"),
    "metropolis_floor": Field(0.1, 0.001, 1.0, "Metropolis: the least target of any light-path vertex, relative to the average VPL contribution (the floor of f_d), so light the camera points miss is still sampled and the image stays unbiased; it also bounds the weight b / (N f_d) of a VPL whose contribution the camera points underestimate"),
    "metropolis_large_step": Field(0.3, 0.0, 1.0, "Metropolis: probability that a step proposes new, independent light paths instead of perturbing the current one"),
    "metropolis_tries": Field(4, 1, 64, "Metropolis: proposals per step (multiple-try Metropolis), traced as one batch"),
    "metropolis_step_size": Field(0.02, 0.0001, 0.5, "Metropolis: largest perturbation of each random number of the light path in a small step"),
    "keep_vpls": Field(False, description="Rejection and Metropolis: keep the VPLs placed for the first frame while only the camera moves (an animation with Persistent Data, a viewport orbit), so frames do not flicker; they stay unbiased for any view but were placed for the first one. Light-tracing VPLs never depend on the camera and are always kept"),
    "global_method": Field("ALL", description="How each point gathers a VPL set: every VPL (exact; cost points x VPLs), tiled stochastic lightcuts (per tile of nearby points a cut of a tree over the VPLs, one VPL drawn per node and gathered by every point of the tile: unbiased, cost points x tile cut), stochastic lightcuts (per point a cut of a tree over the VPLs, one VPL drawn per node: unbiased, cost grows with the log of the VPL count) or lightcuts (the cut refined until every node's error bound is under the cut error: biased; Lambert VPLs only, the others gathered exactly). Not with virtual spherical lights", choices=GLOBAL_METHODS),
    "interleave_size": Field(0, 0, 16, "Interleaved sampling (with the ALL method): each VPL pass's VPLs are dealt into size x size subsets and each pixel of a size x size block gathers its own subset (weighted by their number), so a pass holds that many times the VPLs at the same gather cost: few VPLs' smooth blotches, which no denoiser removes, become noise between neighbouring pixels, which it does. 1 = every point gathers every VPL (the least error undenoised); 0 = automatic: 4 with Denoise, else 1"),
    "tile_cut": Field(512, 1, 65_536, "Tiled stochastic lightcuts: nodes of each tile's cut, one VPL each, which every point of the tile gathers (connections per point)"),
    "tile_points": Field(128, 1, 65_536, "Tiled stochastic lightcuts: G-buffer points of a tile (nearby and facing alike), which share its cut and its VPLs: fewer (or a larger image) make the cut fit each point better, more cost less per point"),
    "stochastic_cut": Field(64, 1, 4096, "Stochastic lightcuts: nodes of each point's cut, one VPL (and one shadow ray) each"),
    "max_cut": Field(1000, 1, 100_000, "Lightcuts: the most nodes of a point's cut (shadow rays per point)"),
    "cut_error": Field(0.02, 0.0001, 1.0, "Lightcuts: refine a point's cut until every node's error bound, and their root-sum-square, are under this fraction of its estimate (Walter et al.'s 2%)"),
    "clamp": Field(0.1, 0.0, 100.0, "Scale-free clamp: the geometry term is capped at 1/(clamp * scene radius)^2. 0 disables clamping, larger values clamp more"),
    "progressive_clamp": Field(False, description="Relax the clamp over VPL passes (bound grows as pass^0.66) so the image converges to the unclamped one"),
    "use_vsl": Field(False, description="Shade with virtual spherical lights instead of clamping, for glossy scenes"),
    "vsl_radius": Field(0.05, 0.0001, 1.0, "Virtual spherical light radius as a fraction of the scene radius"),
    "glossy_route": Field(8.0, 0.0, 1e6, "Glossy receivers whose GGX lobe peaks above this many times a white diffuse surface's value take that lobe's indirect light from camera paths continued through the lobe (direct light and the VPLs at the next hit) instead of from the VPLs, which a sharp lobe turns into bright speckles; 0 = never"),
    "use_local": Field(True, description="Add local VPLs traced from the camera that restore the light removed by clamping"),
    "local_method": Field("TILES", description="Local VPLs over jittered pixel tiles (Davidovic 2010) or per-pixel compensation paths (Kollig & Keller 2004)", choices=LOCAL_METHODS),
    "local_per_pixel": Field(1, 1, 1024, "Local VPLs (or compensation paths) per pixel"),
    "local_tile_size": Field(16, 1, 256, "Side of the pixel tile a local VPL is shared over"),
    "local_visibility": Field(False, description="Tiles: trace a shadow ray from every pixel of a tile to each of its local VPLs (exact) instead of assuming them visible, as the paper's one-sample visibility does (the global VPLs keep the shadows)"),
    "local_glass_samples": Field(2, 1, 256, "Local VPLs per batch at each rough glass point the camera sees (transmission 0.5 or more): it takes all its indirect light from local VPLs of its own (traced through it, as a path tracer does), as the global VPLs' short connections through it are spiky"),
    "local_near_samples": Field(2, 0, 256, "Extra local VPLs per batch at each camera point that faces a surface closer than a quarter of the clamp distance along its normal (a ceiling above a light hung just below it, a floor under an object): the clamp removes most of their indirect light, which their tiles' few local VPLs near them carry noisily; 0 = none"),
    "local_clamp": Field(0.1, 0.0, 100.0, "Scale-free clamp on the connections of local VPLs to the global VPLs, as Clamp: removes rare bright spikes near VPLs; a compensation path one bounce further puts back most of the energy it removes. 0 keeps them unclamped, so Global + Local is the unclamped image"),
    "use_denoising": Field(False, description="Denoise the final Combined with OpenImageDenoise (the library Blender ships; the engine's own a-trous filter where none is found), guided by the Denoising Albedo and Normal it renders for it, as Cycles' Denoise; the noisy image is kept as the Noisy Image pass, the VPL passes stay noisy"),
    "seed": Field(0, 0, 2**31 - 1, "Random seed: the same seed gives the same image bit for bit"),
    "threads": Field(0, 0, 1024, "Worker threads for ray queries; 0 uses all cores"),
    "memory_budget_mb": Field(2048, 64, 1 << 20, "Upper bound for the renderer's working memory; work is chunked to stay under it"),
}


@dataclass(frozen=True)
class Settings:
    noise_threshold: float = FIELDS["noise_threshold"].default
    time_limit: float = FIELDS["time_limit"].default
    auto_samples: bool = FIELDS["auto_samples"].default
    aa_samples: int = FIELDS["aa_samples"].default
    direct_samples: int = FIELDS["direct_samples"].default
    emission_samples: int = FIELDS["emission_samples"].default
    pixel_filter: str = FIELDS["pixel_filter"].default
    filter_width: float = FIELDS["filter_width"].default
    global_samples: int = FIELDS["global_samples"].default
    max_bounces: int = FIELDS["max_bounces"].default
    max_specular_depth: int = FIELDS["max_specular_depth"].default
    distribution: str = FIELDS["distribution"].default
    num_vpls: int = FIELDS["num_vpls"].default
    vpl_passes: int = FIELDS["vpl_passes"].default
    interleave_passes: bool = FIELDS["interleave_passes"].default
    camera_points: int = FIELDS["camera_points"].default
    relative_contributions: bool = FIELDS["relative_contributions"].default
    contribution_floor: float = FIELDS["contribution_floor"].default
    metropolis_floor: float = FIELDS["metropolis_floor"].default
    metropolis_large_step: float = FIELDS["metropolis_large_step"].default
    metropolis_tries: int = FIELDS["metropolis_tries"].default
    metropolis_step_size: float = FIELDS["metropolis_step_size"].default
    keep_vpls: bool = FIELDS["keep_vpls"].default
    global_method: str = FIELDS["global_method"].default
    interleave_size: int = FIELDS["interleave_size"].default
    tile_cut: int = FIELDS["tile_cut"].default
    tile_points: int = FIELDS["tile_points"].default
    stochastic_cut: int = FIELDS["stochastic_cut"].default
    max_cut: int = FIELDS["max_cut"].default
    cut_error: float = FIELDS["cut_error"].default
    clamp: float = FIELDS["clamp"].default
    progressive_clamp: bool = FIELDS["progressive_clamp"].default
    use_vsl: bool = FIELDS["use_vsl"].default
    vsl_radius: float = FIELDS["vsl_radius"].default
    glossy_route: float = FIELDS["glossy_route"].default
    use_local: bool = FIELDS["use_local"].default
    local_method: str = FIELDS["local_method"].default
    local_per_pixel: int = FIELDS["local_per_pixel"].default
    local_tile_size: int = FIELDS["local_tile_size"].default
    local_visibility: bool = FIELDS["local_visibility"].default
    local_glass_samples: int = FIELDS["local_glass_samples"].default
    local_near_samples: int = FIELDS["local_near_samples"].default
    local_clamp: float = FIELDS["local_clamp"].default
    use_denoising: bool = FIELDS["use_denoising"].default
    seed: int = FIELDS["seed"].default
    threads: int = FIELDS["threads"].default
    memory_budget_mb: int = FIELDS["memory_budget_mb"].default

    def __post_init__(self):
        for f in fields(self):
            spec = FIELDS[f.name]
            value = getattr(self, f.name)
            kind = type(spec.default)
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))
                value = float(value)
            if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
                raise SettingsError(f"setting '{f.name}' must be {kind.__name__}, got {value!r}")
            if spec.choices and value not in spec.choices:
                raise SettingsError(f"setting '{f.name}' must be one of {', '.join(spec.choices)}, got {value!r}")
            if spec.minimum is not None and value < spec.minimum:
                raise SettingsError(f"setting '{f.name}' must be >= {spec.minimum}, got {value!r}")
            if spec.maximum is not None and value > spec.maximum:
                raise SettingsError(f"setting '{f.name}' must be <= {spec.maximum}, got {value!r}")
        if self.auto_samples and self.noise_threshold == 0 and self.time_limit == 0:
            raise SettingsError("automatic samples need a noise threshold or a time limit (both are 0)")

    @property
    def interleave(self) -> int:
        """The side of the interleaving pattern (interleave_size, 0 resolved; docs/ALGORITHMS.md 23)."""
        return self.interleave_size or (DENOISED_INTERLEAVE if self.use_denoising else 1)

    @property
    def thread_count(self) -> int:
        return self.threads or os.cpu_count() or 1

    @classmethod
    def from_strings(cls, pairs):
        """Settings from `name=value` strings (the CLI's `--` flags)."""
        values = {}
        for pair in pairs:
            name, sep, text = pair.partition("=")
            name = name.strip().lstrip("-").replace("-", "_")
            if not sep or name not in FIELDS:
                raise SettingsError(f"unknown setting '{pair}' (known: {', '.join(FIELDS)})")
            kind = type(FIELDS[name].default)
            try:
                if kind is bool:
                    if text.lower() not in ("1", "0", "true", "false", "on", "off", "yes", "no"):
                        raise ValueError
                    values[name] = text.lower() in ("1", "true", "on", "yes")
                elif kind is str:
                    values[name] = text.upper()
                else:
                    values[name] = kind(text)
            except ValueError:
                raise SettingsError(f"setting '{name}' expects a {kind.__name__}, got '{text}'") from None
        return cls(**values)
