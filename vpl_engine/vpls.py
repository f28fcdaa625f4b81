"""The VPL set: structure of arrays produced by every distribution method, consumed by every gather.

A VPL i is a light-path vertex y_i on a non-delta surface: position, normal on the side
the light arrived from (shading normal; geometric where the BSDF is pure Lambert, see
distribute/light_tracing.py _vpl_normal), `incoming` (unit, towards the previous path vertex), `power`
= path throughput alpha_i already divided by the number of light paths started (so a set
is a finished estimator: summing the gathers of several sets adds their estimates), the
BSDF parameters at y_i (the gather evaluates the VPL's own BSDF), `depth` (k = k-th
surface hit of the light path) and `group`, the light group (scene.light_groups index,
-1: none) of the emitter its light path started from.
"""
from dataclasses import dataclass, fields
import numpy as np

from .bsdf import BSDFParams


@dataclass
class VPLSet:
    position: np.ndarray   # (N,3) float32
    normal: np.ndarray     # (N,3) float32, unit, on the incoming side
    incoming: np.ndarray   # (N,3) float32, unit, towards the previous vertex
    power: np.ndarray      # (N,3) float32, alpha_i / N_p
    params: BSDFParams     # N entries
    depth: np.ndarray      # (N,) int32, >= 1
    group: np.ndarray = None   # (N,) int32, -1 (the default) for none

    def __post_init__(self):
        if self.group is None:
            self.group = np.full(len(self.position), -1, np.int32)

    def __len__(self):
        return len(self.position)

    def take(self, index):
        return VPLSet(self.position[index], self.normal[index], self.incoming[index], self.power[index],
                      self.params.take(index), self.depth[index], self.group[index])

    @staticmethod
    def concatenate(sets):
        """One set holding all VPLs of `sets` (a non-empty sequence), in order."""
        sets = list(sets)
        return VPLSet(*(np.concatenate([getattr(s, name) for s in sets])
                        for name in ("position", "normal", "incoming", "power")),
                      BSDFParams.concatenate([s.params for s in sets]),
                      np.concatenate([s.depth for s in sets]), np.concatenate([s.group for s in sets]))

    @property
    def nbytes(self):
        return sum(value.nbytes for value in self.to_dict().values() if isinstance(value, np.ndarray))

    def to_dict(self):
        """Plain arrays (for info / export / debugging), BSDF parameters prefixed with `params_`."""
        out = {name: getattr(self, name) for name in ("position", "normal", "incoming", "power", "depth", "group")}
        out.update({f"params_{f.name}": getattr(self.params, f.name) for f in fields(BSDFParams)})
        return out
