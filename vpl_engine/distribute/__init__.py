"""VPL distribution methods: each turns light paths into a VPLSet (vpls.py) for the gather."""
from ..settings import SettingsError


def make_vpls(scene, accel, light_sampler, settings, pass_index):
    """The VPL set of pass `pass_index` (0-based) made by `settings.distribution`.

    The sets of passes 0 .. vpl_passes-1 together hold `settings.num_vpls` light paths and
    their gathers sum to one full estimate."""
    if settings.distribution == "LIGHT_TRACING":
        from .light_tracing import light_tracing_vpls
        return light_tracing_vpls(scene, accel, light_sampler, settings, pass_index)
    raise SettingsError(f"distribution '{settings.distribution}' is not available yet "
                        f"(available: LIGHT_TRACING)")
