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

import io
from typing import Dict, Optional
import warnings

import numpy as np
import torch
from torch import nn

from tvf_planner.models.layers import ResidualFCN


class OnnxTrunk:
    """One ResidualFCN exported to ONNX, run by ONNX Runtime on (B, C, H, W) float32."""

    def __init__(self, fcn: ResidualFCN, in_channels: int, image_shape):
        import onnxruntime  # noqa: F401, an ImportError here is the caller's answer
        self._ort = onnxruntime
        example = torch.zeros(1, in_channels, *image_shape)
        buffer = io.BytesIO()
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter('ignore')
            torch.onnx.export(_Plain(fcn).eval(), (example,), buffer, dynamo=False,
                              input_names=['x'], output_names=['y'], opset_version=17,
                              dynamic_axes={'x': {0: 'batch'}, 'y': {0: 'batch'}})
        self._model = buffer.getvalue()
        self._sessions: Dict[int, object] = {}

    def _session(self):
        threads = torch.get_num_threads()
        if threads not in self._sessions:
            options = self._ort.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            options.graph_optimization_level = self._ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            self._sessions[threads] = self._ort.InferenceSession(
                self._model, options, providers=['CPUExecutionProvider'])
        return self._sessions[threads]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        array = np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)
        (out,) = self._session().run(None, {'x': array})
        return torch.from_numpy(out).to(x.device)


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
