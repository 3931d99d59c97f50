"""One parameter schema per node: declared with descriptions and ranges, validated on set.

A node lists its ``Param``s once; ``ParameterSchema.declare`` declares them with
descriptors (so ``ros2 param describe`` shows ranges and choices), rejects invalid
start-up values with a reason, and installs an on-set callback that rejects invalid
live changes with the same reasons (range, choice, per-value and cross-parameter checks).
"""
import array
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

Check = Callable[[Any], "str | None"]
_INT64_MIN, _INT64_MAX = -2 ** 63, 2 ** 63 - 1


class ParameterSchemaError(ValueError):
    """Invalid parameter value at start-up; the message names parameter, value and reason."""


def plain(value):
    """Parameter value with arrays as lists (rclpy hands out array.array for numeric arrays)."""
    return list(value) if isinstance(value, (array.array, tuple)) else value


@dataclass(frozen=True)
class Param:
    """One declared ROS parameter: default, description, optional range, choices and extra check."""

    name: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    step: float | None = None        # integer ranges only; 0/None = any value in range
    choices: tuple = ()
    read_only: bool = False
    check: Check | None = None       # extra per-value rule returning a reason or None

    def descriptor(self) -> ParameterDescriptor:
        """Return the ParameterDescriptor: description (with the choices), read-only flag and range."""
        extra = f" One of: {', '.join(map(str, self.choices))}." if self.choices else ""
        desc = ParameterDescriptor(description=self.description + extra, read_only=self.read_only)
        bounded = self.min is not None or self.max is not None
        if bounded and not isinstance(self.default, bool):
            # A ROS range has both ends: an open end is the type's extreme.
            if isinstance(self.default, int):
                low = _INT64_MIN if self.min is None else int(self.min)
                high = _INT64_MAX if self.max is None else int(self.max)
                desc.integer_range = [IntegerRange(from_value=low, to_value=high, step=int(self.step or 0))]
            elif isinstance(self.default, float):
                low = -math.inf if self.min is None else float(self.min)
                high = math.inf if self.max is None else float(self.max)
                desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
        return desc

    def reason(self, value) -> str | None:
        """Why ``value`` is invalid for this parameter, or None."""
        if isinstance(value, float) and not math.isfinite(value):
            return f"{self.name} = {value} is not finite"
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if (self.min is not None and value < self.min) or (self.max is not None and value > self.max):
                low = "-inf" if self.min is None else self.min
                high = "inf" if self.max is None else self.max
                return f"{self.name} = {value} is outside [{low}, {high}]"
            base = 0 if self.min is None else int(self.min)
            if self.step and isinstance(value, int) and (value - base) % int(self.step):
                return f"{self.name} = {value} is not {self.min} plus a multiple of {self.step}"
        if self.choices and value not in self.choices:
            return f"{self.name} = {value!r} is not one of {', '.join(map(repr, self.choices))}"
        return self.check(value) if self.check else None


class ParameterSchema:
    """The parameters of one node; ``cross_check(values) -> reason`` checks combinations."""

    def __init__(self, params: Sequence[Param],
                 cross_check: Callable[[Mapping[str, Any]], "str | None"] | None = None,
                 overrides_check: Callable[[set], "str | None"] | None = None):
        self.params = {p.name: p for p in params}
        self.cross_check = cross_check
        self.overrides_check = overrides_check  # sees the names given by params files and -p
        self.values: dict[str, Any] = {}

    def declare(self, node) -> dict[str, Any]:
        """Declare every parameter on ``node`` and return the validated values."""
        if self.overrides_check:
            # rclpy (Jazzy) has no public accessor for the override names, only this attribute.
            reason = self.overrides_check(set(node._parameter_overrides))
            if reason:
                raise ParameterSchemaError(reason)
        for p in self.params.values():
            try:
                node.declare_parameter(p.name, p.default, p.descriptor())
            except (InvalidParameterTypeException, InvalidParameterValueException) as err:
                raise ParameterSchemaError(f"{p.name}: {err}") from None
        values = {name: plain(node.get_parameter(name).value) for name in self.params}
        for name, value in values.items():
            expected = type(self.params[name].default)
            if expected is float and isinstance(value, int):
                value = values[name] = float(value)  # YAML "5" for a double parameter
            reason = self.params[name].reason(value)
            if reason:
                raise ParameterSchemaError(reason)
        reason = self.cross_check(values) if self.cross_check else None
        if reason:
            raise ParameterSchemaError(reason)
        self.values = values
        node.add_on_set_parameters_callback(self._on_set)
        return dict(values)

    def _on_set(self, parameters: Sequence[Parameter]) -> SetParametersResult:
        proposed = dict(self.values)
        for parameter in parameters:
            spec = self.params.get(parameter.name)
            if spec is None:
                continue  # not ours (e.g. use_sim_time)
            value = plain(parameter.value)
            if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if type(value) is not type(spec.default):
                return SetParametersResult(successful=False, reason=(
                    f"{spec.name} must be {type(spec.default).__name__}, got {type(value).__name__}"))
            reason = spec.reason(value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            proposed[spec.name] = value
        reason = self.cross_check(proposed) if self.cross_check else None
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        self.values = proposed
        return SetParametersResult(successful=True)
