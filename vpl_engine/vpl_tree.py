"""A light tree over a VPL set: the clusters of the lightcut gathers (docs/ALGORITHMS.md 18).

The VPLs are the emitters of a light_tree.LightTree, so they share its node bounds (box,
summed intensity, orientation cone), its bottom-up merge and its importance; its
topology comes from light_tree.morton_split (one sort of the VPLs' Morton codes, then
top-down one level at a time: profiled at 109k VPLs, 0.06 s where the emitters' split,
which sorts every level, takes 0.6 s), the VPLs parted by facing first (normal_class).
Each VPL is a point emitter whose intensity is its weight, the channel mean of its
radiant power (its power times its albedo at its incoming direction,
bsdf.feature_albedos), and whose cone is its normal with a cosine's spread (theta_o 0,
theta_e pi/2); a rough glass VPL, which sends light to both sides, the whole sphere
(theta_o pi). On top of the LightTree each node holds the per-channel radiant power of
its VPLs and a representative VPL (Walter et al. 2005), chosen bottom-up: a node takes
its left child's representative with probability (the left child's weight / its own), so
a VPL represents a node with probability (its weight / the node's).
"""
import numpy as np

from . import bsdf, sampling
from .light_tree import LightTree, morton_split

# A VPL's albedo in its weight is at least this: its weight must stay positive wherever
# its BSDF may still reflect (the estimators' probabilities follow the weights).
ALBEDO_FLOOR = 1e-3
# Subtrees of at most this many VPLs choose one by its radiant power alone (LightTree's
# flat_below): below a stochastic cut's nodes the importances of such close siblings
# differ little, and evaluating them was most of the descent (docs/ALGORITHMS.md,
# section 18: 32 made the Cornell box's gathers 1.4-2.1x faster, 64 the area-lights
# room's 1.1-1.2x more, at about the same rel-MSE x time).
FLAT_BELOW = 64


def normal_class(normal, glass):
    """(n,) 0-5 the axis and sign nearest each unit normal, 6 for rough glass (both sides)."""
    axis = np.argmax(np.abs(normal), axis=1)
    negative = normal[np.arange(len(normal)), axis] < 0
    return np.where(glass, 6, 2 * axis + negative)


class VPLTree:
    """Tree over VPLs `vpls` (indices into `vpl_set`, at least one, with power > 0);
    representatives drawn from the streams of (`seed`, `pass_index`); `albedo` (n,3)
    in place of the VPLs' albedos (LIGHTCUTS' bounds need the Lambert albedo itself).

    vpls: the VPLs' indices in vpl_set (the LightTree's emitters are entries of it).
    lights: the LightTree (node 0 the root).
    vpl: (m,) the vpl_set index of each leaf, -1 at inner nodes.
    radiant: (m,3) the nodes' radiant power (power x albedo summed over their VPLs).
    representative: (m,) the vpl_set index of each node's representative;
    representative_radiant: (m,3) its radiant power."""

    def __init__(self, vpl_set, vpls, seed, pass_index, albedo=None):
        self.vpls = vpls = np.asarray(vpls, np.int64)
        if len(vpls) == 0:
            raise ValueError("a VPL tree needs at least one VPL")
        position = vpl_set.position[vpls].astype(np.float64)
        normal = vpl_set.normal[vpls].astype(np.float64)
        # Unit in float64: the cones' angles are exact to rounding, not to float32's 1e-8.
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        params = vpl_set.params.take(vpls)
        if albedo is None:
            albedo = sum(bsdf.feature_albedos(params, normal, vpl_set.incoming[vpls].astype(np.float64))[:2])
        radiant = vpl_set.power[vpls].astype(np.float64) * np.maximum(albedo, ALBEDO_FLOOR)
        n = len(vpls)
        glass = bsdf.has_rough_glass(params)
        facing = normal_class(normal, glass)
        self.lights = tree = LightTree(position, position, radiant.mean(axis=1), normal,
                                       np.where(glass, np.pi, 0.0), np.full(n, 0.5 * np.pi), np.zeros(n, bool),
                                       np.zeros(n, bool), split=lambda centre: morton_split(centre, facing),
                                       flat_below=FLAT_BELOW)
        leaf = tree.left < 0
        m = len(tree.left)
        self.vpl = np.where(leaf, vpls[np.maximum(tree.leaf_emitter, 0)], -1)
        self.radiant = np.zeros((m, 3))
        self.radiant[leaf] = radiant[tree.leaf_emitter[leaf]]
        self.representative = self.vpl.copy()
        self.representative_radiant = self.radiant.copy()
        draw = sampling.rng(seed, sampling.STREAM_LIGHTCUTS, pass_index)
        for level in range(tree.depth - 1, -1, -1):
            ids = tree.levels[level]
            ids = ids[tree.left[ids] >= 0]
            a = tree.left[ids]
            self.radiant[ids] = self.radiant[a] + self.radiant[a + 1]
            left = draw.random(len(ids)) * tree.intensity[ids] < tree.intensity[a]
            self.representative[ids] = np.where(left, self.representative[a], self.representative[a + 1])
            self.representative_radiant[ids] = np.where(left[:, None], self.representative_radiant[a],
                                                        self.representative_radiant[a + 1])

    def __len__(self):
        return len(self.lights.left)

    @property
    def left(self):
        """(m,) left child of each node (its right child is left + 1), -1 at leaves."""
        return self.lights.left
