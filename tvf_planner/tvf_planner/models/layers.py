"""Building blocks shared by the models: a translation-equivariant residual FCN and rigid
pixel sampling (rotate-about-a-pixel, crop, paste) in the image convention of
tvf_perception.workspace.

Why a dilated full-resolution FCN rather than the published strided ResNets: stride-2 layers
make a network equivariant only to shifts by multiples of the total stride, while every conv
here keeps the 80 x 80 grid, so shifting the input by any whole number of pixels shifts the
output by exactly that much (away from the borders). Dilations give the receptive field a
strided encoder would (67 px for dilations 1, 2, 4, 8, 1), and at 16-32 channels an
80 x 80 conv runs in well under a millisecond on this CPU.

Rotation convention: an angle a > 0 turns the displayed image (row down, col right)
counter-clockwise, as cv2.getRotationMatrix2D(+degrees) does, which is a world yaw of +a.
"""

from functools import lru_cache
import math
from typing import Sequence, Tuple

import torch
from torch import nn
import torch.nn.functional as F

from tvf_planner.models.normalization import BACKGROUND


class ConfiguredModel(nn.Module):
    """Base of the models: built from an instance of its `config_class` (kept as
    `config`); `kind` is its name in checkpoints and on the training command line."""

    kind = ''
    config_class: type = object

    def __init__(self, config):
        super().__init__()
        if not isinstance(config, self.config_class):
            raise ValueError(f'{type(self).__name__} needs a {self.config_class.__name__}, '
                             f'got {type(config).__name__}')
        self.config = config


class ResidualBlock(nn.Module):
    """x + conv(relu(conv(x))), then ReLU; no normalisation layer (batch statistics would make
    a prediction depend on the rest of the batch). The second conv starts at zero, so each
    block starts as the identity and a deep stack trains stably without batch norm."""

    def __init__(self, channels: int, dilation: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        nn.init.zeros_(self.conv2.weight)
        nn.init.zeros_(self.conv2.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.conv2(F.relu(self.conv1(x))))


class ResidualFCN(nn.Module):
    """3x3 stem, one residual block per dilation, 1x1 head; 'same' padding throughout."""

    def __init__(self, in_channels: int, width: int, out_channels: int,
                 dilations: Sequence[int]):
        super().__init__()
        self.stem = nn.Conv2d(in_channels, width, 3, padding=1)
        self.blocks = nn.Sequential(*[ResidualBlock(width, d) for d in dilations])
        self.head = nn.Conv2d(width, out_channels, 1)
        to_channels_last(self)

    # A callable that computes forward for no-grad calls (models.runtime.use_onnxruntime
    # sets one); None: torch's own kernels.
    runtime = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.runtime is not None and not torch.is_grad_enabled():
            return self.runtime(x)
        x = x.contiguous(memory_format=torch.channels_last)
        return self.head(self.blocks(F.relu(self.stem(x))))  # (B, out, H, W)


def to_channels_last(module: nn.Module) -> nn.Module:
    """Keep conv weights (and so activations) channels-last: on CPU the backward pass of
    these narrow convs runs 3-5x faster than in the default layout (measured on this
    project's 2-core machine); the numbers are the same."""
    return module.to(memory_format=torch.channels_last)


def table_centred(obs: torch.Tensor) -> torch.Tensor:
    """Shift a normalised observation so that the empty table is 0: the convs' zero padding
    then reads as more empty table, and the borders look like the interior."""
    background = torch.tensor(BACKGROUND, dtype=obs.dtype, device=obs.device)
    return obs - background.view(1, -1, 1, 1)  # (B, 4, H, W)


def rotate_offsets(d_row: torch.Tensor, d_col: torch.Tensor,
                   angle: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Turn pixel offsets counter-clockwise (as displayed) by `angle` radians; broadcasts."""
    cos, sin = torch.cos(angle), torch.sin(angle)
    return d_row * cos - d_col * sin, d_col * cos + d_row * sin


def _normalised_grid(rows: torch.Tensor, cols: torch.Tensor,
                     image_shape: Tuple[int, int]) -> torch.Tensor:
    """grid_sample coordinates (align_corners=True) of fractional pixels (row, col)."""
    height, width = image_shape
    x = cols * (2.0 / (width - 1)) - 1.0
    y = rows * (2.0 / (height - 1)) - 1.0
    return torch.stack([x, y], dim=-1)


def square_offsets(size: int, device=None) -> Tuple[torch.Tensor, torch.Tensor]:
    """(size, size) row and column offsets of a square centred on its middle pixel."""
    half = size // 2
    steps = torch.arange(-half, size - half, dtype=torch.float32, device=device)
    return torch.meshgrid(steps, steps, indexing='ij')


def rotated_patches(features: torch.Tensor, centres: torch.Tensor, angles: torch.Tensor,
                    size: int) -> torch.Tensor:
    """Square patches around `centres`, each turned by every angle.

    patch[b, a, :, i, j] = features[b, :, centre_b + rotate(offset_ij, -angle_a)], bilinear,
    zero outside the image: the content around the centre as it looks after turning it
    counter-clockwise by angle_a about the centre.

    features (B, C, H, W); centres (B, 2) pixel (row, col); angles (A,) radians
    -> (B, A, C, size, size).
    """
    batch, channels, height, width = features.shape
    d_row, d_col = square_offsets(size, features.device)  # (k, k)
    angle = -angles.to(features).view(-1, 1, 1)  # (A, 1, 1)
    src_row, src_col = rotate_offsets(d_row, d_col, angle)  # (A, k, k)
    centres = centres.to(features).view(batch, 1, 1, 1, 2)
    rows = centres[..., 0] + src_row  # (B, A, k, k)
    cols = centres[..., 1] + src_col
    grid = _normalised_grid(rows, cols, (height, width))  # (B, A, k, k, 2)
    grid = grid.view(batch, -1, size, 2)  # (B, A*k, k, 2)
    patches = F.grid_sample(features, grid, mode='bilinear', padding_mode='zeros',
                            align_corners=True)  # (B, C, A*k, k)
    return patches.view(batch, channels, -1, size, size).permute(0, 2, 1, 3, 4)


def rigid_move(image: torch.Tensor, source: torch.Tensor, target: torch.Tensor,
               angle: torch.Tensor) -> torch.Tensor:
    """The whole image moved rigidly: turned by `angle` about pixel `source`, then translated
    so that `source` lands on `target`; nearest-pixel sampling (heightmaps keep sharp
    edges), zero where the source falls outside the image.

    out[b, :, q] = image[b, :, source_b + rotate(q - target_b, -angle_b)].
    image (B, C, H, W); source, target (B, 2) pixels (row, col); angle (B,) -> (B, C, H, W).
    """
    batch, _, height, width = image.shape
    rows = torch.arange(height, dtype=image.dtype, device=image.device).view(1, -1, 1)
    cols = torch.arange(width, dtype=image.dtype, device=image.device).view(1, 1, -1)
    source = source.to(image)
    target = target.to(image)
    angle = -angle.to(image).view(-1, 1, 1)  # (B, 1, 1)
    src_row, src_col = rotate_offsets(rows - target[:, 0].view(-1, 1, 1),
                                      cols - target[:, 1].view(-1, 1, 1), angle)  # (B, H, W)
    grid = _normalised_grid(src_row + source[:, 0].view(-1, 1, 1),
                            src_col + source[:, 1].view(-1, 1, 1), (height, width))
    return F.grid_sample(image, grid, mode='nearest', padding_mode='zeros',
                         align_corners=True)  # (B, C, H, W)


def square_mask(centres: torch.Tensor, size: int, image_shape: Tuple[int, int],
                dtype=torch.float32) -> torch.Tensor:
    """(B, 1, H, W): 1 inside the size x size square centred on each (row, col), else 0."""
    height, width = image_shape
    half = size // 2
    rows = torch.arange(height, device=centres.device).view(1, -1, 1)
    cols = torch.arange(width, device=centres.device).view(1, 1, -1)
    d_row = rows - centres[:, 0].long().view(-1, 1, 1)
    d_col = cols - centres[:, 1].long().view(-1, 1, 1)
    inside = ((d_row >= -half) & (d_row < size - half)
              & (d_col >= -half) & (d_col < size - half))
    return inside.unsqueeze(1).to(dtype)


def correlate(features: torch.Tensor, kernels: torch.Tensor) -> torch.Tensor:
    """Each sample's feature map cross-correlated with its own kernels, 'same' size and zero
    padding: out[b, r, p] = sum_c,o kernels[b, r, c, o] * features[b, c, p + o], with the
    offsets o centred on the kernel's middle pixel.

    Computed with FFTs: the direct grouped conv costs R * C * k^2 multiply-adds per pixel
    and its backward pass is very slow on CPU, while the FFT route is a few per pixel and
    gives the same numbers to float precision.

    features (B, C, H, W); kernels (B, R, C, k, k) with k odd -> (B, R, H, W).
    """
    batch, channels, height, width = features.shape
    size = kernels.shape[-1]
    if kernels.shape[0] != batch or kernels.shape[2] != channels or size % 2 != 1 \
            or kernels.shape[-2] != size:
        raise ValueError(f'kernels must be ({batch}, R, {channels}, k, k) with k odd, got '
                         f'{tuple(kernels.shape)}')
    half = size // 2
    fft_shape = (height + 2 * half, width + 2 * half)
    padded = F.pad(features, (half, half, half, half))  # (B, C, H+2h, W+2h)
    feature_spectrum = torch.fft.rfft2(padded, s=fft_shape)  # (B, C, H+2h, W/2+h+1)
    kernel_spectrum = torch.fft.rfft2(kernels, s=fft_shape)  # (B, R, C, H+2h, W/2+h+1)
    product = torch.einsum('bchw,brchw->brhw', feature_spectrum, kernel_spectrum.conj())
    return torch.fft.irfft2(product, s=fft_shape)[..., :height, :width]  # (B, R, H, W)


@lru_cache(maxsize=8)
def _conjugate_dft_matrices(fft_shape: Tuple[int, int], kernel_size: int,
                            device: torch.device) -> Tuple[torch.Tensor, torch.Tensor]:
    """The conjugated 2-D real DFT of a k x k kernel zero-padded to `fft_shape` (P, Q), as
    matrices: rows (P, k) complex64, columns (k, 2 * (Q // 2 + 1)) float32 with the real
    parts then the imaginary parts (`correlate_inference`)."""
    offsets = torch.arange(kernel_size, dtype=torch.float64)
    rows = torch.arange(fft_shape[0], dtype=torch.float64)
    cols = torch.arange(fft_shape[1] // 2 + 1, dtype=torch.float64)
    row_matrix = torch.polar(torch.ones(len(rows), kernel_size, dtype=torch.float64),
                             2 * math.pi * rows[:, None] * offsets[None] / fft_shape[0])
    col_matrix = torch.polar(torch.ones(kernel_size, len(cols), dtype=torch.float64),
                             2 * math.pi * offsets[:, None] * cols[None] / fft_shape[1])
    columns = torch.cat([col_matrix.real, col_matrix.imag], 1)
    return (row_matrix.to(device=device, dtype=torch.complex64),
            columns.to(device=device, dtype=torch.float32))


def correlate_inference(features: torch.Tensor, kernels: torch.Tensor) -> torch.Tensor:
    """`correlate` computed for inference: the same numbers to float precision (the tests
    compare the two) for about half the work.

    The kernels fill only k x k of the padded FFT grid, so their conjugated spectra are
    two small matrix products (the DFT matrix's rows, the kernel, its columns) rather than
    full 2-D FFTs, and the sum over channels is a running product-sum rather than an
    einsum that materialises its operands. float32 only.

    features (B, C, H, W); kernels (B, R, C, k, k) with k odd -> (B, R, H, W).
    """
    batch, channels, height, width = features.shape
    size = kernels.shape[-1]
    if kernels.ndim != 5 or kernels.shape[0] != batch or kernels.shape[2] != channels \
            or size % 2 != 1 or kernels.shape[-2] != size:
        raise ValueError(f'kernels must be ({batch}, R, {channels}, k, k) with k odd, got '
                         f'{tuple(kernels.shape)}')
    if features.dtype != torch.float32 or kernels.dtype != torch.float32:
        raise ValueError(f'correlate_inference takes float32 tensors, got {features.dtype} '
                         f'and {kernels.dtype}')
    half = size // 2
    fft_shape = (height + 2 * half, width + 2 * half)
    bins = fft_shape[1] // 2 + 1
    padded = F.pad(features, (half, half, half, half))
    feature_spectrum = torch.fft.rfft2(padded, s=fft_shape)  # (B, C, P, Q/2+1)
    row_dft, col_dft = _conjugate_dft_matrices(fft_shape, size, features.device)
    count = kernels.shape[0] * kernels.shape[1] * channels  # N = B * R * C kernels
    along_cols = (kernels.reshape(count * size, size) @ col_dft).view(count, size, 2, bins)
    along_cols = torch.complex(along_cols[:, :, 0], along_cols[:, :, 1])  # (N, k, Q/2+1)
    spectrum = row_dft @ along_cols.permute(1, 0, 2).reshape(size, count * bins)
    spectrum = spectrum.view(fft_shape[0], *kernels.shape[:3], bins).permute(1, 2, 3, 0, 4)
    product = spectrum[:, :, 0] * feature_spectrum[:, None, 0]  # (B, R, P, Q/2+1)
    for channel in range(1, channels):
        product += spectrum[:, :, channel] * feature_spectrum[:, None, channel]
    return torch.fft.irfft2(product, s=fft_shape)[..., :height, :width]  # (B, R, H, W)
