"""Light group passes (Cycles' Combined_<group>, docs/ALGORITHMS.md 16): the light that
left each group's emitters, in every component.

The stages compute their light split by group slot (LightSampler.group_slot: one slot
per group, the last for the emitters in none) when the scene has light groups; the
GroupFilm keeps those sums beside the pipeline's own and turns them into the passes,
normalised as the components are. The slots of a component sum to it (float rounding),
so the groups' passes and the last slot sum to Combined.
"""
import numpy as np

from .passes import DIRECT, DIRECT_EMISSION, GLOBAL, LOCAL, light_group_passes

COMPONENTS = (DIRECT, GLOBAL, LOCAL)


def weighted(throughput, light):
    """throughput (n,3) times light (n,3), or light split by group and / or lobe
    category (n, slots, 3), (n, 3, 3), (n, slots, 3, 3)."""
    return throughput.reshape((len(throughput),) + (1,) * (light.ndim - 2) + (3,)) * light


def slot_of(group, slots):
    """The slots of light group indices `group` (-1: none) in a split by group with `slots`
    slots: a group's own index, the last slot for the emitters in none."""
    group = np.asarray(group, np.int64)
    return np.where(group >= 0, group, slots - 1)
# VPL Direct's share the camera sees (the emission stage), kept apart as pipeline.Render does.
EMISSION = "emission"


class GroupFilm:
    """The per-slot sums of one render's components for light groups `groups` (names),
    over `num_pixels` pixels, with `slots` = len(groups) + 1."""

    def __init__(self, groups, slots, num_pixels):
        self.groups = list(groups)
        self.sums = {name: np.zeros((num_pixels, slots, 3)) for name in COMPONENTS + (EMISSION,)}

    def add(self, component, rows, split):
        """Add `split` (n, slots, 3) to the component's sums at `rows` (a slice) -> its
        sum over the slots, the unsplit light."""
        self.sums[component][rows] += split
        return split.sum(axis=1)

    def images(self, direct_count, global_scale, local_batches, h, w, parts=False):
        """The light group passes (RGBA h x w x 4), each component normalised as
        pipeline.Render.passes does it (direct: per sample, plus the emission the camera
        sees; global: times global_scale; local: per finished batch), non-finite pixels
        set to zero; with `parts` also the components of each, keyed (pass name, component),
        the emission the camera sees apart from the direct light (DIRECT_EMISSION), as the
        Render's."""
        count = direct_count[:, None, None]
        sums = self.sums
        direct = np.where(count > 0, sums[DIRECT] / np.maximum(count, 1), 0.0)
        components = {
            DIRECT: direct,
            GLOBAL: sums[GLOBAL] * global_scale,
            LOCAL: sums[LOCAL] / local_batches if local_batches else np.zeros_like(sums[LOCAL]),
        }
        if parts:
            components[DIRECT_EMISSION] = sums[EMISSION]
        else:
            components[DIRECT] = direct + sums[EMISSION]
        alpha = np.ones((h, w, 1), np.float32)
        out = {}
        for slot, spec in enumerate(light_group_passes(self.groups)):
            rgb = {}
            for name, split in components.items():
                image = split[:, slot].astype(np.float32).reshape(h, w, 3)
                image[~np.all(np.isfinite(image), axis=2)] = 0.0
                rgb[name] = image
                if parts:
                    out[spec.name, name] = image
            out[spec.name] = np.concatenate([sum(rgb.values()), alpha], axis=2)
        return out
