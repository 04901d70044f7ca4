"""A demo run's mapping configuration, with no numba import: the distributed demo's own
process needs it for the center's TOML before it starts any child (deploy.serial, which
holds the serial pipeline, imports numba's kernels)."""

from __future__ import annotations

from .demo_options import DemoOptions


def mapping_config(opts: DemoOptions):
    """The resolved mapping configuration of a demo run (a mapping.config.MappingConfig):
    the simulation preset, checked (mapping.config_check); odometry in PositionUpdate is the
    tracker's own argument."""
    from mrmap.mapping.config_check import check_config
    from mrmap.mapping.presets import simulation

    return check_config(simulation(), "demo mapping config")
