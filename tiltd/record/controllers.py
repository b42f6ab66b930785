"""What replay drives: a controller with a pure step and its state and inputs from logged dicts."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["DataclassController", "ReplayController"]


class ReplayController(Protocol):
    """What replay needs from a controller."""

    def step(self, state: Any, inputs: Any) -> tuple[Any, Any]: ...
    def state_from_dict(self, d: Mapping[str, Any]) -> Any: ...
    def inputs_from_dict(self, d: Mapping[str, Any]) -> Any: ...


@dataclass(frozen=True, slots=True)
class DataclassController:
    """Adapts a pure step function and dataclasses with ``from_dict`` to ``ReplayController``."""

    step_fn: Callable[[Any, Any], tuple[Any, Any]]
    state_cls: Any
    inputs_cls: Any

    def step(self, state: Any, inputs: Any) -> tuple[Any, Any]:
        return self.step_fn(state, inputs)

    def state_from_dict(self, d: Mapping[str, Any]) -> Any:
        return self.state_cls.from_dict(d)

    def inputs_from_dict(self, d: Mapping[str, Any]) -> Any:
        return self.inputs_cls.from_dict(d)
