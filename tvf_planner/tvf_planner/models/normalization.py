"""The network input normalisation, defined once for every model, dataset and search.

The constants are the TVF authors' (REFERENCE section 2): colour (rgb / 255 - mean) / std and
height (h_m - mean) / std. The paper's foresight L1 figures are in these normalised units,
so every loss and metric in this package is computed on tensors made here.

A normalised observation is a (4, H, W) float32 tensor: channels R, G, B, height.
"""


import numpy as np
import torch

from tvf_perception.observation import Observation

COLOR_MEAN = 0.18877631
COLOR_STD = 0.07276466
HEIGHT_MEAN_M = 0.00509261
HEIGHT_STD_M = 0.00903967
NUM_CHANNELS = 4
COLOR_CHANNELS = slice(0, 3)
HEIGHT_CHANNEL = 3

# Per-channel offset and scale: normalised = (raw - mean) / std with raw colour in [0, 1].
_MEAN = np.array([COLOR_MEAN] * 3 + [HEIGHT_MEAN_M], dtype=np.float32)
_STD = np.array([COLOR_STD] * 3 + [HEIGHT_STD_M], dtype=np.float32)

# The empty (background-filtered) table, colour 0 and height 0, in normalised units: what
# augmentation fills uncovered pixels with and what the foresight crops are pasted onto.
BACKGROUND = tuple(float(v) for v in -_MEAN / _STD)


def normalize_arrays(color: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 colour and (..., H, W) metres -> (..., 4, H, W) float32."""
    color = np.asarray(color)
    height_m = np.asarray(height_m, dtype=np.float32)
    if color.shape[-1] != 3 or color.shape[:-1] != height_m.shape or color.dtype != np.uint8:
        raise ValueError(f'need (..., H, W, 3) uint8 colour and (..., H, W) heights, got '
                         f'{color.shape} {color.dtype} and {height_m.shape}')
    raw = np.concatenate([color.astype(np.float32) / 255.0, height_m[..., None]], axis=-1)
    normalised = (raw - _MEAN) / _STD  # (..., H, W, 4)
    return np.ascontiguousarray(np.moveaxis(normalised, -1, -3))


def observation_to_tensor(observation: Observation) -> torch.Tensor:
    """One observation as a normalised (4, H, W) float32 tensor."""
    return torch.from_numpy(normalize_arrays(observation.color, observation.height_m))


def tensor_heights_m(tensors: torch.Tensor) -> torch.Tensor:
    """The height channel of normalised (..., 4, H, W) tensors in metres, (..., H, W)
    float64, as the model sees it (not clipped at the table, unlike tensor_to_observation)."""
    return tensors[..., HEIGHT_CHANNEL, :, :].double() * HEIGHT_STD_M + HEIGHT_MEAN_M


def tensor_to_observation(tensor: torch.Tensor) -> Observation:
    """Invert `observation_to_tensor` (colour rounded and clipped to uint8, heights >= 0)."""
    if tensor.ndim != 3 or tensor.shape[0] != NUM_CHANNELS:
        raise ValueError(f'need a (4, H, W) tensor, got shape {tuple(tensor.shape)}')
    values = tensor.detach().to('cpu', torch.float32).numpy()
    raw = np.moveaxis(values, 0, -1) * _STD + _MEAN  # (H, W, 4)
    color = np.clip(np.rint(raw[..., :3] * 255.0), 0, 255).astype(np.uint8)
    height_m = np.maximum(raw[..., 3], 0.0).astype(np.float32)
    return Observation(np.ascontiguousarray(color), np.ascontiguousarray(height_m))
