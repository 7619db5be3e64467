"""Vehicle dynamics models: the kinematic bicycle and the PENN ensemble (its torch
module `PENN`, and `EnsembleDynamics`, its Rust evaluation for the controller)."""

from safenav.dynamics.ensemble import PROPAGATIONS, EnsembleDynamics
from safenav.dynamics.jrd import jensen_renyi_divergence
from safenav.dynamics.kinematic import KinematicBicycle

__all__ = ["PROPAGATIONS", "EnsembleDynamics", "KinematicBicycle", "jensen_renyi_divergence"]


def __getattr__(name: str) -> object:
    # torch is imported only when the torch module is asked for.
    if name == "PENN":
        from safenav.dynamics.penn import PENN

        return PENN
    raise AttributeError(f"module 'safenav.dynamics' has no attribute {name!r}")
