"""Goal-conditioned transporter network (GCTN): where to pick and where (and turned how far)
to place, given the current and the goal observation.

As published (Seita et al.; TVF paper section III-B):
- attention: an FCN on concat(o_t, o_g) gives Q_pick logits over the H x W pixels;
- transport: three FCNs, key and query on o_t and goal on o_g; the goal features multiply
  both (element-wise) before the query map is cropped around the pick, turned into R
  rotations and correlated with the goal-fused key map, giving Q_place over H x W x R.
Rotation bin r means the held object turns counter-clockwise (as displayed; a world yaw of
+2 pi r / R) between pick and place. Losses: cross-entropy to the demonstrated pick pixel
and to the demonstrated place pixel and rotation bin.

The backbone is this project's (models/layers.py): dilated residual FCNs at full resolution
with 16-24 channels instead of the 9.8M-parameter ResNet43_8s, so that one forward takes a
few tens of milliseconds on two CPU cores and the argmax is exactly translation
equivariant.
"""

from dataclasses import dataclass
import math
from typing import Dict, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from tvf_perception.observation import Observation
from tvf_perception.validation import require_positive_int
from tvf_perception.workspace import PickPlace, Pose2D, Workspace, wrap_angle
from tvf_planner.models.config import ModelConfig
from tvf_planner.models.layers import (ConfiguredModel, correlate, correlate_inference,
                                       ResidualFCN, rotated_patches, table_centred)
from tvf_planner.models.normalization import observation_to_tensor


@dataclass(frozen=True)
class GCTNConfig(ModelConfig):
    """GCTN architecture.

    Attributes:
        attention_width: channels of the attention FCN (it compares o_t with o_g, so it
            gets the widest trunk).
        transport_width: channels of each of the three transport FCNs.
        feature_channels: channels of the key / query / goal feature maps that are fused and
            correlated (Ravens uses 3); the correlation costs R * C * crop^2 multiply-adds
            per pixel, so this is kept small.
        dilations: one residual block per entry; its dilation sets the receptive field,
            3 + 4 * sum(dilations) pixels.
        crop_size: side in pixels of the square cut around the pick and correlated (odd);
            21 px = 13 cm holds a 4 cm block with its neighbours.
        num_rotations: R, the place-rotation bins over a full turn (36: 10 degrees each).
    """

    attention_width: int = 24
    transport_width: int = 16
    feature_channels: int = 4
    dilations: Tuple[int, ...] = (1, 2, 4, 8, 1)
    crop_size: int = 21
    num_rotations: int = 36

    def __post_init__(self):
        super().__post_init__()
        require_positive_int('attention_width', self.attention_width)
        require_positive_int('transport_width', self.transport_width)
        require_positive_int('feature_channels', self.feature_channels)
        self._require_dilations()
        self._require_odd_window('crop_size')
        require_positive_int('num_rotations', self.num_rotations)


@dataclass(frozen=True)
class GCTNPrediction:
    """GCTN output for a batch of B (observation, goal) pairs.

    pick_logits (B, H, W); pick_pixels (B, 2) long (row, col), the argmax of each;
    place_logits (B, H, W, R) for that pick.
    """

    pick_logits: torch.Tensor
    pick_pixels: torch.Tensor
    place_logits: torch.Tensor

    def pick_probabilities(self) -> torch.Tensor:
        batch = self.pick_logits.shape[0]
        return F.softmax(self.pick_logits.reshape(batch, -1), -1).view_as(self.pick_logits)

    def place_probabilities(self) -> torch.Tensor:
        batch = self.place_logits.shape[0]
        return F.softmax(self.place_logits.reshape(batch, -1), -1).view_as(self.place_logits)

    def best_places(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """(B, 2) argmax place pixels (row, col) and (B,) their rotation bins."""
        batch, _, width, rotations = self.place_logits.shape
        flat = self.place_logits.reshape(batch, -1).argmax(-1)
        pixel, rotation = flat // rotations, flat % rotations
        return torch.stack([pixel // width, pixel % width], -1), rotation


@dataclass(frozen=True)
class GoalEncoding:
    """What GCTN computes from the goal alone (`GCTN.encode_goal`), so that a planner that
    evaluates many observations against one goal computes it once: the table-centred goal
    (1, 4, H, W), the attention's second input, and the goal stream's features
    (1, C, H, W), which multiply the key and query features."""

    goal: torch.Tensor
    centred: torch.Tensor
    features: torch.Tensor


def rotation_bin(delta_yaw, num_rotations: int):
    """Nearest of `num_rotations` bins over a full turn for a place - pick yaw in radians
    (any range; a scalar gives an int, an array an int64 array)."""
    bins = np.rint(np.asarray(delta_yaw, dtype=np.float64) / (2 * math.pi / num_rotations))
    bins = bins.astype(np.int64) % num_rotations
    return int(bins) if bins.ndim == 0 else bins


def bin_angle(rotation, num_rotations: int):
    """The yaw in [-pi, pi) of rotation bin(s): the inverse of `rotation_bin`."""
    angle = np.asarray(rotation, dtype=np.float64) * (2 * math.pi / num_rotations)
    return wrap_angle(angle)


def flat_argmax_pixels(logits: torch.Tensor) -> torch.Tensor:
    """(B, H, W) -> (B, 2) long (row, col) of each map's maximum."""
    batch, _, width = logits.shape
    flat = logits.reshape(batch, -1).argmax(-1)
    return torch.stack([flat // width, flat % width], -1)


class GCTN(ConfiguredModel):
    kind = 'gctn'
    config_class = GCTNConfig

    def __init__(self, config: GCTNConfig):
        super().__init__(config)
        self.attention = ResidualFCN(8, config.attention_width, 1, config.dilations)
        features = config.feature_channels
        self.key = ResidualFCN(4, config.transport_width, features, config.dilations)
        self.query = ResidualFCN(4, config.transport_width, features, config.dilations)
        self.goal = ResidualFCN(4, config.transport_width, features, config.dilations)
        self.register_buffer('rotation_angles', torch.arange(config.num_rotations)
                             * (2 * math.pi / config.num_rotations), persistent=False)

    # --- networks -----------------------------------------------------------------------
    def pick_logits(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """obs, goal (B, 4, H, W) normalised -> Q_pick logits (B, H, W)."""
        self._check_images(obs, goal)
        both = torch.cat([table_centred(obs), table_centred(goal)], 1)  # (B, 8, H, W)
        return self.attention(both)[:, 0]

    def place_logits(self, obs: torch.Tensor, goal: torch.Tensor,
                     pick_pixels: torch.Tensor) -> torch.Tensor:
        """obs, goal (B, 4, H, W), pick_pixels (B, 2) -> Q_place logits (B, H, W, R)."""
        self._check_images(obs, goal)
        batch = obs.shape[0]
        if pick_pixels.shape != (batch, 2):
            raise ValueError(f'pick_pixels must be ({batch}, 2), got {tuple(pick_pixels.shape)}')
        obs, goal = table_centred(obs), table_centred(goal)
        return self._place_from_features(obs, self.goal(goal), pick_pixels, correlate)

    def _place_from_features(self, centred_obs: torch.Tensor, goal_features: torch.Tensor,
                             pick_pixels: torch.Tensor, correlation) -> torch.Tensor:
        """Q_place logits (B, H, W, R) from the table-centred obs (B, 4, H, W) and the goal
        features (B or 1, C, H, W), correlated with `correlation` (layers.correlate or
        layers.correlate_inference)."""
        key = self.key(centred_obs) * goal_features  # (B, C, H, W)
        query = self.query(centred_obs) * goal_features  # (B, C, H, W)
        kernels = rotated_patches(query, pick_pixels, self.rotation_angles,
                                  self.config.crop_size)  # (B, R, C, k, k)
        # Scaled like an attention dot product so that the untrained logits are O(1).
        scale = 1.0 / math.sqrt(self.config.feature_channels * self.config.crop_size ** 2)
        return (correlation(key, kernels) * scale).permute(0, 2, 3, 1)  # (B, H, W, R)

    def forward(self, batch: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, float]]:
        """Training loss. batch: obs, goal (B, 4, H, W); pick, place (B, 2) long (row, col);
        rotation (B,) long bins. Returns (loss, {'pick_loss', 'place_loss'})."""
        obs, goal = batch['obs'], batch['goal']
        pick, place, rotation = batch['pick'].long(), batch['place'].long(), batch['rotation']
        size = obs.shape[0]
        height, width = obs.shape[-2:]
        pick_logits = self.pick_logits(obs, goal).reshape(size, -1)
        pick_loss = F.cross_entropy(pick_logits, pick[:, 0] * width + pick[:, 1])
        place_logits = self.place_logits(obs, goal, pick).reshape(size, -1)
        rotations = self.config.num_rotations
        place_index = (place[:, 0] * width + place[:, 1]) * rotations + rotation.long()
        place_loss = F.cross_entropy(place_logits, place_index)
        loss = pick_loss + place_loss
        return loss, {'pick_loss': float(pick_loss.detach()),
                      'place_loss': float(place_loss.detach())}

    # --- inference ----------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, obs: torch.Tensor, goal: torch.Tensor) -> GCTNPrediction:
        """Batched inference: Q_pick for each pair and Q_place for its argmax pick."""
        pick_logits = self.pick_logits(obs, goal)
        pick_pixels = flat_argmax_pixels(pick_logits)
        return GCTNPrediction(pick_logits, pick_pixels,
                              self.place_logits(obs, goal, pick_pixels))

    @torch.no_grad()
    def encode_goal(self, goal: torch.Tensor) -> GoalEncoding:
        """The goal's share of `predict`, computed once: goal (4, H, W) normalised."""
        expected = (4, *self.config.image_shape)
        if goal.ndim != 3 or tuple(goal.shape) != expected:
            raise ValueError(f'goal must be {expected}, got {tuple(goal.shape)}')
        centred = table_centred(goal[None])
        return GoalEncoding(goal=goal, centred=centred, features=self.goal(centred))

    @torch.no_grad()
    def predict_encoded(self, obs: torch.Tensor, encoding: GoalEncoding) -> GCTNPrediction:
        """`predict` for a batch of observations (B, 4, H, W) against one encoded goal:
        the same maps to float precision, without the goal stream and with the cheaper
        correlation (layers.correlate_inference)."""
        if not isinstance(encoding, GoalEncoding):
            raise ValueError(f'encoding must be a GoalEncoding, got {type(encoding).__name__}')
        self._check_images(obs, encoding.centred.expand_as(obs))
        centred = table_centred(obs)
        both = torch.cat([centred, encoding.centred.expand_as(centred)], 1)  # (B, 8, H, W)
        pick_logits = self.attention(both)[:, 0]
        pick_pixels = flat_argmax_pixels(pick_logits)
        place_logits = self._place_from_features(centred, encoding.features, pick_pixels,
                                                 correlate_inference)
        return GCTNPrediction(pick_logits, pick_pixels, place_logits)

    def reset(self) -> None:
        """GCTN keeps no state between steps."""

    def select_action(self, observation: Observation, goal: Observation,
                      workspace: Workspace) -> PickPlace:
        """The argmax action as world SE(2) poses (pick yaw 0, place yaw = the rotation)."""
        if not self.config.matches_workspace(workspace):
            raise ValueError(f'model grid {self.config.image_shape} at '
                             f'{self.config.pixel_size_m} m does not match {workspace}')
        device = next(self.parameters()).device
        obs = observation_to_tensor(observation).unsqueeze(0).to(device)
        goal_tensor = observation_to_tensor(goal).unsqueeze(0).to(device)
        prediction = self.predict(obs, goal_tensor)
        place_pixels, rotation = prediction.best_places()
        pick_xy = workspace.pixel_to_world(*prediction.pick_pixels[0].tolist())
        place_xy = workspace.pixel_to_world(*place_pixels[0].tolist())
        yaw = float(bin_angle(int(rotation[0]), self.config.num_rotations))
        return PickPlace(Pose2D(*pick_xy, 0.0), Pose2D(*place_xy, yaw))

    def _check_images(self, obs: torch.Tensor, goal: torch.Tensor) -> None:
        expected = (4, *self.config.image_shape)
        if obs.ndim != 4 or tuple(obs.shape[1:]) != expected or goal.shape != obs.shape:
            raise ValueError(f'obs and goal must both be (B, {expected}), got '
                             f'{tuple(obs.shape)} and {tuple(goal.shape)}')
