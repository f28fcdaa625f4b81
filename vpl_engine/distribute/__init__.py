"""VPL distribution methods: each turns light paths into a VPLSet (vpls.py) for the gather."""
from ..settings import SettingsError


def make_vpls(scene, accel, light_sampler, settings, pass_index, stats=None, cancel=None, cache=None):
    """The VPL set of pass `pass_index` (0-based) made by `settings.distribution`.

    The sets of passes 0 .. vpl_passes-1 together hold `settings.num_vpls` light paths and
    their gathers sum to one full estimate. `stats`, when a dict, accumulates the method's
    statistics over the passes (rejection and Metropolis; contribution.record). `cancel()`
    is polled between batches of light paths: once True the set is incomplete (callers
    poll cancel themselves and drop it). `cache`, when a dict kept over the passes of one
    render, keeps what the passes share (rejection and Metropolis: their pilot)."""
    if settings.distribution == "LIGHT_TRACING":
        from .light_tracing import light_tracing_vpls
        return light_tracing_vpls(scene, accel, light_sampler, settings, pass_index, cancel)
    if settings.distribution == "REJECTION":
        from .rejection import rejection_vpls
        return rejection_vpls(scene, accel, light_sampler, settings, pass_index, stats, cancel=cancel, cache=cache)
    if settings.distribution == "METROPOLIS":
        from .metropolis import metropolis_vpls
        return metropolis_vpls(scene, accel, light_sampler, settings, pass_index, stats, cancel=cancel, cache=cache)
    raise SettingsError(f"unknown distribution '{settings.distribution}'")
