"""`safenav reproduce`: the paper's pipeline and tables from one command, resumable,
on local cores or a Ray cluster (`pipeline` for the stages, `config` for the
settings, `report` for what it writes)."""

from safenav.reproduce.config import ReproduceConfig, load_config
from safenav.reproduce.pipeline import STAGES, reproduce

__all__ = ["STAGES", "ReproduceConfig", "load_config", "reproduce"]
