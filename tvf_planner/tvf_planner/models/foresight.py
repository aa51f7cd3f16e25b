"""The visual foresight (VF) model: o_{t+1} = f(o_t, a_t) (TVF paper section III-A).

The action is drawn in image space, which keeps the model a plain FCN and so translation
equivariant:
- M_pick (1 ch): 1 inside a square mask centred on the pick pixel;
- M_place (4 ch): o_t turned by delta-theta about the pick pixel, the square around the pick
  cut out and pasted at the place pixel, on an empty table (colour 0, height 0)
  elsewhere: "cut at the pick, turn, paste at the place".
An FCN with residual blocks and no batch norm reads concat(o_t, M_pick, M_place) (9 ch).
By default (output_mode 'composite', see ForesightConfig) its output says, per pixel of the
pick and place squares, how much of the pasted cut and of the empty table replaces o_t,
plus a residual; the published 'direct' output (the FCN emits o_{t+1}) and a plain
residual are kept as options. The composite output learns the same function several times
faster on this project's CPU budget.
Loss: L1 in normalised units with the height channel weighted 5x (the paper's weighting).
"""

import abc
from dataclasses import dataclass
from typing import Dict, Tuple

import torch
from torch import nn

from tvf_perception.validation import require_positive_float, require_positive_int
from tvf_planner.models.config import ModelConfig
from tvf_planner.models.layers import (ConfiguredModel, paste_windows, ResidualFCN, rigid_move,
                                       square_mask, table_centred)
from tvf_planner.models.normalization import BACKGROUND, COLOR_CHANNELS, HEIGHT_CHANNEL


OUTPUT_MODES = {'direct': 4, 'residual': 4, 'composite': 6}  # FCN output channels


def foresight_l1(prediction: torch.Tensor, target: torch.Tensor,
                 height_weight: float) -> Tuple[torch.Tensor, Dict[str, float]]:
    """Weighted L1 of (B, 4, H, W) normalised images: per pixel (|dR| + |dG| + |dB| +
    w |dH|) / (3 + w), averaged; also the plain colour and height L1 over the whole image
    (the paper's metric) as floats."""
    error = (prediction - target).abs()  # (B, 4, H, W)
    l1_color = error[:, COLOR_CHANNELS].mean()
    l1_height = error[:, HEIGHT_CHANNEL].mean()
    loss = (3.0 * l1_color + height_weight * l1_height) / (3.0 + height_weight)
    return loss, {'l1_color': float(l1_color.detach()), 'l1_height': float(l1_height.detach())}


def check_action_batch(obs: torch.Tensor, pick: torch.Tensor, place: torch.Tensor,
                       dtheta: torch.Tensor, image_shape: Tuple[int, int]) -> None:
    batch = obs.shape[0]
    if obs.ndim != 4 or tuple(obs.shape[1:]) != (4, *image_shape):
        raise ValueError(f'obs must be (B, 4, {image_shape[0]}, {image_shape[1]}), '
                         f'got {tuple(obs.shape)}')
    if pick.shape != (batch, 2) or place.shape != (batch, 2) or dtheta.shape != (batch,):
        raise ValueError(f'need pick and place ({batch}, 2) and dtheta ({batch},), got '
                         f'{tuple(pick.shape)}, {tuple(place.shape)}, {tuple(dtheta.shape)}')


@dataclass(frozen=True)
class ForesightConfig(ModelConfig):
    """VF architecture and loss.

    Attributes:
        mask_size: side in pixels of the pick mask and of the pasted crop (odd). The
            published mask is 13.75 cm (44 px at 3.125 mm); 21 px at 6.25 mm is 13.1 cm.
        width: channels of the residual FCN (the published ResNet36_4s has 64 at a quarter
            of the resolution; 32 at full resolution costs about the same per pixel).
        dilations: one residual block per entry (receptive field 3 + 4 * sum).
        output_mode: how the FCN's output becomes o_{t+1}:
            'direct': the FCN outputs o_{t+1} (4 ch), as published;
            'residual': o_t + FCN (4 ch);
            'composite': o_t + g [a (P - o_t) + b (E - o_t) + r], with per-pixel a, b and
            a 4-channel r from the FCN (6 ch), P the pasted crop (M_place), E the empty
            table and g the union of the pick and place squares: "copy the cut here" and
            "uncover the table here" become single numbers to learn, r fixes the heights
            of stacked blocks, and nothing changes outside the two squares (the paper's
            observation that the scene changes only near the pick and the place).
            'residual' and 'composite' start as the identity (zero head).
        height_loss_weight: weight of the height channel's L1 against each colour channel.
    """

    mask_size: int = 21
    width: int = 32
    dilations: Tuple[int, ...] = (1, 2, 4, 8, 2, 1)
    output_mode: str = 'composite'
    height_loss_weight: float = 5.0

    def __post_init__(self):
        super().__post_init__()
        self._require_odd_window('mask_size')
        require_positive_int('width', self.width)
        self._require_dilations()
        if self.output_mode not in OUTPUT_MODES:
            raise ValueError(f'output_mode must be one of {sorted(OUTPUT_MODES)}, got '
                             f'{self.output_mode!r}')
        require_positive_float('height_loss_weight', self.height_loss_weight)


def action_images(obs: torch.Tensor, pick: torch.Tensor, place: torch.Tensor,
                  dtheta: torch.Tensor, mask_size: int, table_zero: bool = False) -> torch.Tensor:
    """M_pick and M_place of a batch: (B, 4, H, W) normalised obs, (B, 2) pick and place
    pixels (row, col), (B,) delta-theta in radians -> (B, 5, H, W).

    M_place is in normalised units, or shifted so that the empty table is 0 with
    `table_zero` (what the network reads, see layers.table_centred).
    """
    image_shape = tuple(obs.shape[-2:])
    pick_mask = square_mask(pick, mask_size, image_shape, obs.dtype)  # (B, 1, H, W)
    place_mask = square_mask(place, mask_size, image_shape, obs.dtype)  # (B, 1, H, W)
    # Moving the whole image and keeping the square around the place is the paper's recipe
    # (turn o_t about the pick, crop the square at the pick, paste it at the place) in one
    # sampling call.
    moved = rigid_move(table_centred(obs), pick, place, dtheta) * place_mask  # (B, 4, H, W)
    if not table_zero:
        moved = moved + torch.tensor(BACKGROUND, dtype=obs.dtype,
                                     device=obs.device).view(1, -1, 1, 1)
    return torch.cat([pick_mask, moved], 1)  # (B, 5, H, W)


class ForesightNetwork(ConfiguredModel, abc.ABC):
    """Base of the foresight models: a subclass defines forward_images(obs, pick, place,
    dtheta) -> the predicted next observations (with gradients); the training loss and the
    inference follow from it. Its config has `height_loss_weight`."""

    @abc.abstractmethod
    def forward_images(self, obs: torch.Tensor, pick: torch.Tensor, place: torch.Tensor,
                       dtheta: torch.Tensor) -> torch.Tensor:
        """The predicted next observations (B, 4, H, W), with gradients."""

    def forward(self, batch: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, float]]:
        """Training loss. batch: obs, next_obs (B, 4, H, W); pick, place (B, 2);
        dtheta (B,). Returns (loss, {'l1_color', 'l1_height'})."""
        prediction = self.forward_images(batch['obs'], batch['pick'], batch['place'],
                                         batch['dtheta'])
        return foresight_l1(prediction, batch['next_obs'], self.config.height_loss_weight)

    @torch.no_grad()
    def predict(self, obs: torch.Tensor, pick: torch.Tensor, place: torch.Tensor,
                dtheta: torch.Tensor) -> torch.Tensor:
        """Batched inference: (B, 4, H, W) obs, (B, 2) pick / place pixels, (B,) radians ->
        predicted next observations (B, 4, H, W) in normalised units."""
        return self.forward_images(obs, pick, place, dtheta)


class VisualForesight(ForesightNetwork):
    kind = 'vf'
    config_class = ForesightConfig

    def __init__(self, config: ForesightConfig):
        super().__init__(config)
        self.fcn = ResidualFCN(9, config.width, OUTPUT_MODES[config.output_mode],
                               config.dilations)
        if config.output_mode != 'direct':
            nn.init.zeros_(self.fcn.head.weight)
            nn.init.zeros_(self.fcn.head.bias)

    # Inference (no grad) in the composite mode computes the FCN's output only on the pick
    # and place squares, the only pixels it changes (ResidualFCN.windows): the same
    # numbers for about a quarter less work. The planner's fast path turns it on
    # (search.policies.load_policy); False keeps the whole-image FCN.
    windowed_inference = False

    def forward_images(self, obs: torch.Tensor, pick: torch.Tensor, place: torch.Tensor,
                       dtheta: torch.Tensor) -> torch.Tensor:
        """Predicted o_{t+1} (B, 4, H, W), normalised, with gradients."""
        check_action_batch(obs, pick, place, dtheta, self.config.image_shape)
        masks = action_images(obs, pick, place, dtheta, self.config.mask_size, table_zero=True)
        centred = table_centred(obs)
        mode = self.config.output_mode
        inputs = torch.cat([centred, masks], 1)
        if mode == 'composite' and self.windowed_inference and not torch.is_grad_enabled():
            out = self._squares_only(inputs, pick, place)
        else:
            out = self.fcn(inputs)  # (B, 4 or 6, H, W)
        if mode == 'direct':
            return out + (obs - centred)
        if mode == 'residual':
            return obs + out
        # In table-centred units the empty table is 0, so "uncover" is b * (0 - o_t).
        pasted = masks[:, 1:]  # (B, 4, H, W)
        gate = torch.maximum(masks[:, :1], square_mask(place, self.config.mask_size,
                                                       self.config.image_shape, obs.dtype))
        copy, uncover, residual = out[:, :1], out[:, 1:2], out[:, 2:]
        return obs + gate * (copy * (pasted - centred) - uncover * centred + residual)

    def _squares_only(self, inputs: torch.Tensor, pick: torch.Tensor,
                      place: torch.Tensor) -> torch.Tensor:
        """The FCN's output on the pick and place squares, zero elsewhere (B, 6, H, W)."""
        batch = torch.arange(len(inputs), device=pick.device)[:, None]
        centres = torch.cat([torch.cat([batch, pick.long()], 1),
                             torch.cat([batch, place.long()], 1)])  # (2B, 3)
        side = self.config.mask_size
        windows = self.fcn.windows(inputs, centres, side)  # (2B, 6, side, side)
        return paste_windows(windows, centres, side,
                             (len(inputs), windows.shape[1], *inputs.shape[-2:]))
