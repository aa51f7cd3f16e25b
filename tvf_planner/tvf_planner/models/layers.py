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

from dataclasses import dataclass
from functools import lru_cache
import math
from typing import Optional, Sequence, Tuple

import numpy as np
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

    @property
    def dilations(self) -> Tuple[int, ...]:
        return tuple(block.conv1.dilation[0] for block in self.blocks)

    def windows(self, x: torch.Tensor, centres: torch.Tensor, side: int) -> torch.Tensor:
        """forward(x) on side x side windows only (inference): (N, out, side, side), window
        n centred on pixel centres[n] = (batch index, row, col) of x (B, in, H, W), side
        odd. The same numbers as cropping forward(x) (window pixels outside the image are
        unspecified), for less work: the blocks whose outputs are needed only near the
        windows (`TailPlan`) run on windows of the image, their convs without padding,
        with what lies outside the image held at zero as the padding holds it."""
        if torch.is_grad_enabled():
            raise ValueError('ResidualFCN.windows is for inference (no grad) only')
        centres = torch.as_tensor(centres, dtype=torch.long).reshape(-1, 3)
        plan = TailPlan.choose(self.dilations, side, tuple(x.shape[-2:]),
                               len(centres) / max(1, len(x)))
        if plan is None:
            return crop_windows(self(x), centres, side)
        if hasattr(self.runtime, 'windows'):
            return self.runtime.windows(x, centres, plan)
        inputs = [crop_windows(tensor, centres, size)
                  for tensor, size in zip(fcn_head(self, x, plan), plan.input_sides)]
        inside = inside_windows(centres, plan.input_sides[0], tuple(x.shape[-2:]))
        return fcn_tail(self, inputs, inside, plan)


@dataclass(frozen=True)
class TailPlan:
    """Where a ResidualFCN's windowed tail starts (`ResidualFCN.windows`): at conv
    `start_conv` (1 or 2) of block `start_block`; everything before runs on the whole
    image. `sides[j]` is the side of block j's output window (its input's is
    sides[j] + 4 d_j, its first conv's output sides[j] + 2 d_j). The tail reads the
    block's input window (start_conv 1), or its first conv's output window and its input
    at sides[start_block] for the residual (start_conv 2)."""

    start_block: int
    start_conv: int
    sides: Tuple[int, ...]
    dilations: Tuple[int, ...]

    @property
    def input_sides(self) -> Tuple[int, ...]:
        """Sides of the tail's inputs, in the order fcn_head returns them."""
        side, dilation = self.sides[self.start_block], self.dilations[self.start_block]
        return (side + 4 * dilation,) if self.start_conv == 1 else (side + 2 * dilation, side)

    @staticmethod
    @lru_cache(maxsize=32)
    def choose(dilations: Tuple[int, ...], side: int, image_shape: Tuple[int, int],
               windows_per_image: float) -> Optional['TailPlan']:
        """The start that costs the fewest conv output pixels for `windows_per_image`
        windows of `side` (the 1x1 head's output) on each image of `image_shape`, or None
        when no windowed tail costs less than the whole image."""
        if side % 2 != 1:
            raise ValueError(f'window side must be odd, got {side}')
        count = len(dilations)
        sides = [0] * count
        width = side
        for j in reversed(range(count)):
            sides[j] = width
            width += 4 * dilations[j]
        pixels = image_shape[0] * image_shape[1]
        best, best_cost = None, 2 * count * pixels
        windowed = 0.0
        for j in reversed(range(count)):
            conv1 = (sides[j] + 2 * dilations[j]) ** 2
            for start_conv, cost in (
                    (2, (2 * j + 1) * pixels + windows_per_image * (windowed + sides[j] ** 2)),
                    (1, 2 * j * pixels + windows_per_image * (windowed + sides[j] ** 2
                                                              + conv1))):
                if cost < best_cost:
                    best, best_cost = (j, start_conv), cost
            windowed += sides[j] ** 2 + conv1
        if best is None:
            return None
        return TailPlan(best[0], best[1], tuple(sides), tuple(dilations))


def fcn_head(fcn: ResidualFCN, x: torch.Tensor, plan: TailPlan) -> Tuple[torch.Tensor, ...]:
    """The whole-image part of a windowed ResidualFCN (`TailPlan`): the inputs of the tail."""
    a = F.relu(fcn.stem(x))
    for block in fcn.blocks[:plan.start_block]:
        a = block(a)
    if plan.start_conv == 1:
        return (a,)
    return F.relu(fcn.blocks[plan.start_block].conv1(a)), a


def _valid_conv(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    return F.conv2d(x, conv.weight, conv.bias, dilation=conv.dilation)


def _centre_crop(x: torch.Tensor, side: int) -> torch.Tensor:
    margin = (x.shape[-1] - side) // 2
    return x[..., margin:margin + side, margin:margin + side]


def fcn_tail(fcn: ResidualFCN, inputs: Sequence[torch.Tensor], inside: torch.Tensor,
             plan: TailPlan) -> torch.Tensor:
    """The windowed part of a ResidualFCN (`TailPlan`) on the windows of fcn_head's
    outputs; inside (N, 1, S, S), S the first input's side: 1 where a window pixel lies
    in the image. Convs without padding, and every activation multiplied by `inside`, so
    that what lies beyond the image reads as the padding's zeros."""
    j = plan.start_block
    if plan.start_conv == 1:
        (x,) = inputs
        h = F.relu(_valid_conv(fcn.blocks[j].conv1, x))
        h = h * _centre_crop(inside, h.shape[-1])
    else:
        h, x = inputs
    for index in range(j, len(fcn.blocks)):
        block = fcn.blocks[index]
        if index > j:
            h = F.relu(_valid_conv(block.conv1, x))
            h = h * _centre_crop(inside, h.shape[-1])
        side = plan.sides[index]
        x = F.relu(_centre_crop(x, side) + _valid_conv(block.conv2, h))
        x = x * _centre_crop(inside, side)
    return fcn.head(x)


def crop_windows(x: torch.Tensor, centres: torch.Tensor, side: int) -> torch.Tensor:
    """(N, C, side, side): the windows of x (B, C, H, W) centred on centres (N, 3) =
    (batch index, row, col), zero outside the image; side odd. On the CPU through numpy,
    whose slicing costs less per window than torch's."""
    if x.device.type == 'cpu':
        return torch.from_numpy(crop_window_arrays(x.numpy(), centres.tolist(), side))
    return crop_window_arrays(x, centres.tolist(), side)


def crop_window_arrays(x, centres: Sequence[Sequence[int]], side: int):
    """crop_windows on a numpy array or a tensor (B, C, H, W), centres a list of
    (b, row, col)."""
    shape = (len(centres), x.shape[1], side, side)
    out = x.new_zeros(shape) if isinstance(x, torch.Tensor) else np.zeros(shape, x.dtype)
    for n, (b, rows, cols, window_rows, window_cols) in enumerate(
            _window_slices(centres, side, tuple(x.shape[-2:]))):
        out[n, :, window_rows, window_cols] = x[b, :, rows, cols]
    return out


def _window_slices(centres: Sequence[Sequence[int]], side: int, image_shape):
    """Per window (b, image rows, image cols, window rows, window cols) as slices of the
    part of the window that lies in the image (windows wholly outside are left out)."""
    half = side // 2
    height, width = image_shape
    for b, row, col in centres:
        top, left = row - half, col - half
        r0, c0 = max(top, 0), max(left, 0)
        r1, c1 = min(top + side, height), min(left + side, width)
        if r0 < r1 and c0 < c1:
            yield (b, slice(r0, r1), slice(c0, c1), slice(r0 - top, r1 - top),
                   slice(c0 - left, c1 - left))


def inside_windows(centres: torch.Tensor, side: int, image_shape: Tuple[int, int]
                   ) -> torch.Tensor:
    """(N, 1, side, side) float: 1 where a window's pixel lies in the image."""
    half = side // 2
    steps = torch.arange(side) - half
    rows = centres[:, 1, None] + steps  # (N, side)
    cols = centres[:, 2, None] + steps
    inside_rows = (rows >= 0) & (rows < image_shape[0])
    inside_cols = (cols >= 0) & (cols < image_shape[1])
    return (inside_rows[:, :, None] & inside_cols[:, None, :]).unsqueeze(1).float()


def paste_windows(windows: torch.Tensor, centres: torch.Tensor, side: int,
                  shape: Tuple[int, ...]) -> torch.Tensor:
    """The inverse of crop_windows on the window pixels: a zero (B, C, H, W) tensor of
    `shape` with each window's in-image pixels written at its place, in order (a later
    window overwrites an earlier one where they overlap)."""
    out = windows.new_zeros(shape)
    for n, (b, rows, cols, window_rows, window_cols) in enumerate(
            _window_slices(centres.tolist(), side, shape[-2:])):
        out[b, :, rows, cols] = windows[n, :, window_rows, window_cols]
    return out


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
    if batch > 1:
        # One sample at a time: a sample's kernel spectra (R * C * P * (Q/2+1) complex, 6 MB
        # for GCTN) stay in the cache, where a batch's do not (two samples at once took
        # 2.5-3 times one); the numbers are the same.
        return torch.cat([correlate_inference(features[b:b + 1], kernels[b:b + 1])
                          for b in range(batch)])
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
