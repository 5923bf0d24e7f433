"""rccm-verify core: Lie groups, control-affine systems, networks, RCCM condition assembly,
checkpoints and simulation. No training loop, no solver, no report code lives here.

`so3` and `so2` are exported as modules (`rccm_verify.lie.so3.exp`), since `exp`/`log` would be ambiguous at
package level. Importing the package registers the built-in systems ("quadrotor", "linear",
"pvtol").
"""

from rccm_verify.lie import so2, so3
from rccm_verify.io.checkpoint import (
    Checkpoint,
    checkpoint_from_dict,
    checkpoint_to_dict,
    load_checkpoint,
    save_checkpoint,
)
from rccm_verify.config import (
    dataclass_from_dict,
    dataclass_to_dict,
    load_dataclass,
    load_toml,
    merge_overrides,
)
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain, Samples, default_domain
from rccm_verify.errors import CheckpointError, ConfigError, InputError, UserError
from rccm_verify.systems.quadrotor.geometric import GeometricController, GeometricGains, geometric_control
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.systems.pvtol.domain import PVTOLDomain
from rccm_verify.systems.pvtol.dynamics import PVTOL, PVTOLParams
from rccm_verify.conditions.lmi import (
    RCCMBlocks,
    SystemTerms,
    assemble,
    assemble_chunks,
    c1_block,
    system_terms,
)
from rccm_verify.networks import MLP, Controller, DualMetric, MLPSpec, default_quadrotor_specs
from rccm_verify.systems.quadrotor.planner import (
    Circle,
    FlatOutput,
    Hover,
    Reference,
    Spiral,
    make_trajectory,
    plan,
)
from rccm_verify.systems.quadrotor.dynamics import POS, ROT, VEL, Quadrotor, QuadrotorParams, split_state, state_from
from rccm_verify.systems.quadrotor.simulation import (
    NeuralController,
    PlannedReference,
    SampledEstimator,
    SimulationResult,
    case_study_disturbance,
    simulate,
)
from rccm_verify.systems.quadrotor.state_box import StateBox, box_from_domain, box_states, sample_box_states
from rccm_verify.systems.quadrotor.ude import UDE
from rccm_verify.systems.base import (
    ControlAffineSystem,
    FieldTerms,
    make_system,
    register_system,
    registered_systems,
)

__all__ = [
    "so2", "so3",
    "Checkpoint", "checkpoint_from_dict", "checkpoint_to_dict", "load_checkpoint",
    "save_checkpoint",
    "dataclass_from_dict", "dataclass_to_dict", "load_dataclass", "load_toml", "merge_overrides",
    "Box", "QuadrotorDomain", "Samples", "default_domain",
    "CheckpointError", "ConfigError", "InputError", "UserError",
    "LinearSystem", "PVTOL", "PVTOLParams", "PVTOLDomain",
    "RCCMBlocks", "SystemTerms", "assemble", "assemble_chunks", "c1_block", "system_terms",
    "StateBox", "box_from_domain", "box_states", "sample_box_states",
    "MLP", "Controller", "DualMetric", "MLPSpec", "default_quadrotor_specs",
    "POS", "ROT", "VEL", "Quadrotor", "QuadrotorParams", "split_state", "state_from",
    "GeometricController", "GeometricGains", "geometric_control",
    "Circle", "FlatOutput", "Hover", "Reference", "Spiral", "make_trajectory", "plan",
    "NeuralController", "PlannedReference", "SampledEstimator", "SimulationResult",
    "case_study_disturbance", "simulate", "UDE",
    "ControlAffineSystem", "FieldTerms", "make_system", "register_system", "registered_systems",
]
