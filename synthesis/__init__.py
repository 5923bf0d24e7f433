"""Training of neural RCCMs / CCMs and their controllers, built on `rccm_verify`."""

from synthesis.config import MineConfig, TrainConfig, load_train_config
from synthesis.hard_examples import mine_hard, snap_to_vertices, violation_score
from synthesis.losses import LossTerms, ccm_loss, lpd_exact, lpd_random, rccm_loss
from synthesis.model import RCCMModel, build_model
from synthesis.state_mining import mine_states
from synthesis.train import TrainResult, batch_loss, train, validate
from synthesis.validation import condition_fractions

__all__ = [
    "TrainConfig", "load_train_config", "LossTerms", "ccm_loss", "lpd_exact", "lpd_random",
    "rccm_loss", "RCCMModel", "build_model", "TrainResult", "batch_loss", "train", "validate",
    "condition_fractions", "mine_hard", "snap_to_vertices", "violation_score", "MineConfig",
    "mine_states",
]
