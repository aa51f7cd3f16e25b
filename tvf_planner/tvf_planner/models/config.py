"""What every model configuration shares: the image grid it was built for, its checks
(tvf_perception.validation's and the models' own), and a plain-dict form that checkpoints
store (torch.load weights_only=True reads only plain containers, so no dataclass goes into
a file)."""

from dataclasses import dataclass, fields
import math
from typing import Any, Dict, Tuple

from tvf_perception.validation import (require_odd_int, require_positive_float,
                                       require_positive_int)
from tvf_perception.workspace import Workspace


@dataclass(frozen=True)
class ModelConfig:
    """Base of the model configurations.

    Attributes:
        image_shape: (rows, cols) of the heightmap grid the model runs on; a checkpoint only
            loads for a workspace with this grid.
        pixel_size_m: metres per pixel of that grid; the crop and mask sizes in pixels are
            chosen for it, so a model does not transfer to another resolution.
    """

    image_shape: Tuple[int, int] = (80, 80)
    pixel_size_m: float = 0.00625

    def __post_init__(self):
        shape = tuple(self.image_shape) if isinstance(self.image_shape, (list, tuple)) \
            else self.image_shape
        if not isinstance(shape, tuple) or len(shape) != 2:
            raise ValueError(f'image_shape must be (rows, cols), got {self.image_shape!r}')
        for value in shape:
            require_positive_int('image_shape entries', value, minimum=8)
        object.__setattr__(self, 'image_shape', shape)
        require_positive_float('pixel_size_m', self.pixel_size_m)
        object.__setattr__(self, 'pixel_size_m', float(self.pixel_size_m))

    def _tuple_field(self, name: str) -> Tuple:
        """Turn a list field (as read from a checkpoint) into a tuple, in place."""
        value = getattr(self, name)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f'{name} must be a sequence, got {value!r}')
        value = tuple(value)
        object.__setattr__(self, name, value)
        return value

    def _require_dilations(self) -> None:
        """The field `dilations`: a non-empty sequence of positive ints, made a tuple."""
        dilations = self._tuple_field('dilations')
        if not dilations:
            raise ValueError(f'dilations must name at least one block, got {dilations!r}')
        for value in dilations:
            require_positive_int('dilations entries', value)

    def _require_odd_window(self, name: str) -> None:
        """The field `name`: an odd window size >= 3, smaller than the image."""
        value = getattr(self, name)
        require_odd_int(name, value, minimum=3)
        if value >= min(self.image_shape):
            raise ValueError(f'{name} must be smaller than the image {self.image_shape}, '
                             f'got {value}')

    def to_dict(self) -> Dict[str, Any]:
        """Plain types only (tuples become lists) for a weights_only checkpoint."""
        data = {}
        for field_ in fields(self):
            value = getattr(self, field_.name)
            data[field_.name] = list(value) if isinstance(value, tuple) else value
        return data

    @classmethod
    def from_dict(cls, data: Dict[str, Any]) -> 'ModelConfig':
        if not isinstance(data, dict):
            raise ValueError(f'{cls.__name__} needs a dict, got {type(data).__name__}')
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'{cls.__name__} has no fields {unknown}')
        return cls(**data)

    def matches_workspace(self, workspace: Workspace) -> bool:
        return (tuple(workspace.shape) == self.image_shape
                and math.isclose(workspace.pixel_size_m, self.pixel_size_m, rel_tol=1e-9))

    @classmethod
    def for_workspace(cls, workspace: Workspace, **overrides) -> 'ModelConfig':
        return cls(image_shape=tuple(workspace.shape), pixel_size_m=workspace.pixel_size_m,
                   **overrides)
