"""Latent Dynamics: the paper's baseline for the foresight model (section IV-E).

An encoder maps o_t to a latent L of (H/2, W/2, 64): 40 x 40 x 64 on the 80 x 80 grid, the
published latent size. The action (u_pick, v_pick, u_place, v_place, sin, cos of the place
rotation), pixels scaled to [-1, 1], is tiled to (H/2, W/2, 6) and concatenated with L, and
a decoder reconstructs o_{t+1} from the 70-channel map. As in the paper there is no skip
path from o_t to the output: the baseline must reconstruct the image from the latent,
which is what encoding the action in a latent space costs. Same loss, data and budget as
the VF model.
"""

from dataclasses import dataclass
from typing import Tuple

import torch
from torch import nn
import torch.nn.functional as F

from tvf_perception.validation import require_positive_float, require_positive_int
from tvf_planner.models.config import ModelConfig
from tvf_planner.models.foresight import check_action_batch, ForesightNetwork
from tvf_planner.models.layers import ResidualBlock, table_centred, to_channels_last

ACTION_FEATURES = 6


@dataclass(frozen=True)
class LatentDynamicsConfig(ModelConfig):
    """Latent Dynamics architecture and loss.

    Attributes:
        latent_channels: channels of the half-resolution latent (64 as published).
        width: channels of the full-resolution layers of encoder and decoder.
        encoder_blocks: residual blocks on the latent before the action joins it.
        decoder_blocks: residual blocks on the latent + action map.
        height_loss_weight: weight of the height channel's L1 against each colour channel.
    """

    latent_channels: int = 64
    width: int = 32
    encoder_blocks: int = 3
    decoder_blocks: int = 3
    height_loss_weight: float = 5.0

    def __post_init__(self):
        super().__post_init__()
        if any(v % 2 for v in self.image_shape):
            raise ValueError(f'image_shape must be even for the half-resolution latent, '
                             f'got {self.image_shape}')
        require_positive_int('latent_channels', self.latent_channels)
        require_positive_int('width', self.width)
        require_positive_int('encoder_blocks', self.encoder_blocks, minimum=0)
        require_positive_int('decoder_blocks', self.decoder_blocks, minimum=0)
        require_positive_float('height_loss_weight', self.height_loss_weight)


def action_features(pick: torch.Tensor, place: torch.Tensor, dtheta: torch.Tensor,
                    image_shape: Tuple[int, int]) -> torch.Tensor:
    """(B, 6): pick and place pixels scaled to [-1, 1], sin and cos of the rotation."""
    scale = torch.tensor([image_shape[0] - 1, image_shape[1] - 1], dtype=torch.float32,
                         device=pick.device)
    pick = pick.float() / scale * 2 - 1
    place = place.float() / scale * 2 - 1
    dtheta = dtheta.float()
    return torch.cat([pick, place, torch.sin(dtheta)[:, None], torch.cos(dtheta)[:, None]], 1)


class LatentDynamics(ForesightNetwork):
    kind = 'latent'
    config_class = LatentDynamicsConfig

    def __init__(self, config: LatentDynamicsConfig):
        super().__init__(config)
        width, latent = config.width, config.latent_channels
        self.encoder = nn.Sequential(
            nn.Conv2d(4, width, 3, padding=1), nn.ReLU(), ResidualBlock(width, 1),
            nn.Conv2d(width, latent, 3, stride=2, padding=1), nn.ReLU(),
            *[ResidualBlock(latent, 1) for _ in range(config.encoder_blocks)])
        self.fuse = nn.Conv2d(latent + ACTION_FEATURES, latent, 1)
        self.decoder = nn.Sequential(
            *[ResidualBlock(latent, 1) for _ in range(config.decoder_blocks)],
            nn.ConvTranspose2d(latent, width, 4, stride=2, padding=1), nn.ReLU(),
            ResidualBlock(width, 1), nn.Conv2d(width, 4, 1))
        to_channels_last(self)

    def forward_images(self, obs: torch.Tensor, pick: torch.Tensor, place: torch.Tensor,
                       dtheta: torch.Tensor) -> torch.Tensor:
        check_action_batch(obs, pick, place, dtheta, self.config.image_shape)
        centred = table_centred(obs).contiguous(memory_format=torch.channels_last)
        latent = self.encoder(centred)  # (B, 64, H/2, W/2)
        action = action_features(pick, place, dtheta, self.config.image_shape)  # (B, 6)
        tiled = action.to(latent)[:, :, None, None].expand(-1, -1, *latent.shape[-2:])
        fused = F.relu(self.fuse(torch.cat([latent, tiled], 1)))  # (B, 64, H/2, W/2)
        # The decoder speaks table-centred units too (0 is the empty table).
        return self.decoder(fused) + (obs - table_centred(obs))  # (B, 4, H, W)
