"""The learned models, by the name the training CLI and the checkpoints use."""

from tvf_planner.models.foresight import ForesightConfig, VisualForesight
from tvf_planner.models.gctn import GCTN, GCTNConfig
from tvf_planner.models.latent_dynamics import LatentDynamics, LatentDynamicsConfig

MODEL_CLASSES = {
    'gctn': GCTN,
    'vf': VisualForesight,
    'latent': LatentDynamics,
}

__all__ = ['MODEL_CLASSES', 'GCTN', 'GCTNConfig', 'VisualForesight', 'ForesightConfig',
           'LatentDynamics', 'LatentDynamicsConfig']
