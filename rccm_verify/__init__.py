"""rccm-verify core: Lie groups, control-affine systems, networks, RCCM condition assembly,
checkpoints and simulation. No training loop, no solver, no report code lives here.

Public names are re-exported below as the modules land; import submodules for the rest.
"""

from rccm_verify.errors import CheckpointError, ConfigError, InputError, UserError

__all__ = ["CheckpointError", "ConfigError", "InputError", "UserError"]
