"""Inference runtime of the models' convolutional trunks (`layers.ResidualFCN`): ONNX
Runtime on the CPU, chosen by measurement (bench/bench_planning_latency.py, docs/results.md
"Planning latency"): on this project's CPU it runs the trunks about a quarter to a third
faster than torch's own kernels, frozen TorchScript gaining less, with the same numbers to
float precision (about 1e-6 on the logits).

    use_onnxruntime(model)   # every ResidualFCN of `model` runs no-grad calls through ORT

Only no-grad calls (inference) take the ONNX route; training, and any call with autograd
on, keeps torch's. The trunk is exported from its weights when `use_onnxruntime` is called,
so a model whose weights change afterwards must be enabled again; the planner enables only
the models it loaded for planning (search.policies). Each torch thread count gets its own
session with that many intra-op threads, so torch.set_num_threads governs both runtimes.
"""

import copy
import io
from typing import Dict, Optional, Tuple
import warnings

import numpy as np
import torch
from torch import nn

from tvf_planner.models.layers import (crop_window_arrays, fcn_head, fcn_tail, inside_windows,
                                       ResidualFCN, TailPlan)


class OnnxTrunk:
    """One ResidualFCN exported to ONNX, run by ONNX Runtime on (B, C, H, W) float32."""

    def __init__(self, fcn: ResidualFCN, in_channels: int, image_shape):
        import onnxruntime  # noqa: F401, an ImportError here is the caller's answer
        self._ort = onnxruntime
        # The weights as they are now, for the windowed parts exported later.
        runtime = fcn.__dict__.pop('runtime', None)
        try:
            self._fcn = copy.deepcopy(fcn).eval()
        finally:
            if runtime is not None:
                fcn.runtime = runtime
        self._in_channels = in_channels
        self._image_shape = tuple(image_shape)
        example = torch.zeros(1, in_channels, *image_shape)
        self._model = _export(_Plain(fcn), (example,), ['x'], ['y'])
        self._sessions: Dict[Tuple, object] = {}
        self._parts: Dict[Tuple, bytes] = {}  # (plan, 'head' or 'tail') -> ONNX model

    def _session(self, key=None, model: Optional[bytes] = None):
        threads = torch.get_num_threads()
        if (threads, key) not in self._sessions:
            options = self._ort.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            options.graph_optimization_level = self._ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            self._sessions[(threads, key)] = self._ort.InferenceSession(
                self._model if model is None else model, options,
                providers=['CPUExecutionProvider'])
        return self._sessions[(threads, key)]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        (out,) = self._session().run(None, {'x': _array(x)})
        return torch.from_numpy(out).to(x.device)

    # The windowed trunk (layers.ResidualFCN.windows): its whole-image head and its tail,
    # each exported once per TailPlan.
    def _part(self, plan: TailPlan, part: str):
        key = (plan, part)
        if key not in self._parts:
            if part == 'head':
                example = (torch.zeros(1, self._in_channels, *self._image_shape),)
                names = ['x'], [f'y{i}' for i in range(len(plan.input_sides))]
            else:
                width = self._fcn.stem.out_channels
                example = tuple(torch.zeros(2, width, side, side)
                                for side in plan.input_sides) \
                    + (torch.zeros(2, 1, plan.input_sides[0], plan.input_sides[0]),)
                names = [f'x{i}' for i in range(len(plan.input_sides))] + ['inside'], ['y']
            self._parts[key] = _export(_Part(self._fcn, plan, part), example, *names)
        return self._session(key, self._parts[key])

    def windows(self, x: torch.Tensor, centres: torch.Tensor, plan: TailPlan) -> torch.Tensor:
        """layers.ResidualFCN.windows through ONNX Runtime, for a windowed plan."""
        head = self._part(plan, 'head').run(None, {'x': _array(x)})
        listed = centres.tolist()
        feeds = {f'x{i}': crop_window_arrays(array, listed, side)
                 for i, (array, side) in enumerate(zip(head, plan.input_sides))}
        feeds['inside'] = inside_windows(centres, plan.input_sides[0],
                                         self._image_shape).numpy()
        (out,) = self._part(plan, 'tail').run(None, feeds)
        return torch.from_numpy(out).to(x.device)


def _array(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)


def _export(module: nn.Module, example, input_names, output_names) -> bytes:
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter('ignore')
        torch.onnx.export(module.eval(), example, buffer, dynamo=False,
                          input_names=input_names, output_names=output_names,
                          opset_version=17,
                          dynamic_axes={name: {0: 'batch'}
                                        for name in input_names + output_names})
    return buffer.getvalue()


class _Part(nn.Module):
    """The head or the tail of a windowed trunk (layers.fcn_head, layers.fcn_tail)."""

    def __init__(self, fcn: ResidualFCN, plan: TailPlan, part: str):
        super().__init__()
        self.fcn, self.plan, self.part = fcn, plan, part

    def forward(self, *inputs):
        if self.part == 'head':
            return fcn_head(self.fcn, inputs[0], self.plan)
        return fcn_tail(self.fcn, inputs[:-1], inputs[-1], self.plan)


class _Plain(nn.Module):
    """The trunk's forward without the channels-last copy (ONNX has no memory format)."""

    def __init__(self, fcn: ResidualFCN):
        super().__init__()
        self.fcn = fcn

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fcn.head(self.fcn.blocks(torch.relu(self.fcn.stem(x))))


def onnxruntime_available() -> bool:
    try:
        import onnxruntime  # noqa: F401
        import onnx  # noqa: F401
    except ImportError:
        return False
    return True


def use_onnxruntime(model: nn.Module) -> Optional[nn.Module]:
    """Route every ResidualFCN of `model` (on the CPU, with a ModelConfig image_shape)
    through ONNX Runtime for no-grad calls; returns the model, or None when ONNX Runtime
    is not installed or the model is not on the CPU (it is left as it was)."""
    config = getattr(model, 'config', None)
    image_shape = getattr(config, 'image_shape', None)
    if image_shape is None or not onnxruntime_available():
        return None
    if any(p.device.type != 'cpu' for p in model.parameters()):
        return None
    for module in model.modules():
        if isinstance(module, ResidualFCN):
            module.runtime = OnnxTrunk(module, module.stem.in_channels, tuple(image_shape))
    return model
