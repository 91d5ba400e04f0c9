"""ROS parameters of the suite's nodes, declared from specs and validated in one place.

Every node describes its parameters as a tuple of :class:`ParamSpec` (name, default, unit,
range, read-only, allowed strings) and hands them to :class:`ParameterSet` together with a
``build`` function that turns the full name -> value mapping into the core's validated
dataclasses (``StageParams``, ``AdaptiveDitherParams``, ``PidGains``, ``DitherParams`` ...,
which raise ``ValueError`` with a reason). :meth:`ParameterSet.validate` is the one place a
value is judged:

1. type: a double parameter accepts an INTEGER (``ros2 param set /node k_p 100``) and stores it
   as the double 100.0 (converted in rclpy's pre-set callback, so the stored type never
   changes); any other type mismatch is refused;
2. read-only, finite, range and allowed strings (the descriptor shows the same range, so
   ``ros2 param describe`` tells the user);
3. consistency: ``build`` on the candidate values (e.g. ``a_min > a_max``, unknown waveform).

A refusal returns ``SetParametersResult(successful=False, reason=...)``, changes nothing and
is counted (``refusals``, reported in /diagnostics). An accepted change is applied by the
node's ``apply(config, changed_names)`` in rclpy's post-set callback, i.e. between two
callbacks of the executor: it takes effect on the next command period.

This module imports rclpy only inside :class:`ParameterSet` (the specs are plain data).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
import math
from typing import Any

Value = bool | int | float | str


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter.

    Attributes
    ----------
    name : parameter name (dots nest in YAML: ``x.M``)
    default : default value; its Python type sets the ROS type (bool, int, float, str)
    description : meaning with the SI unit in brackets
    low, high : inclusive range (None: unbounded on that side; only checked then)
    read_only : True where a live change is unsafe or meaningless (structure, mode)
    choices : allowed strings (string parameters)
    """

    name: str
    default: Value
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        """'bool', 'integer', 'double' or 'string'."""
        if isinstance(self.default, bool):
            return 'bool'
        if isinstance(self.default, int):
            return 'integer'
        if isinstance(self.default, float):
            return 'double'
        if isinstance(self.default, str):
            return 'string'
        raise TypeError(f'{self.name}: unsupported default {self.default!r}')

    def with_default(self, default: Value) -> 'ParamSpec':
        """Return a copy with another default of the same kind."""
        if self.kind == 'double':
            default = float(default)
        return ParamSpec(self.name, default, self.description, self.low, self.high,
                         self.read_only, self.choices)

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is refused for this parameter, or None if it is acceptable.

        Integers are acceptable for doubles (converted); bools are not numbers here.
        """
        kind = self.kind
        if kind == 'double':
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f'{self.name} must be a double, got {type(value).__name__} {value!r}'
            value = float(value)
            if not math.isfinite(value):
                return f'{self.name} must be finite, got {value!r}'
        elif kind == 'integer':
            if isinstance(value, bool) or not isinstance(value, int):
                return f'{self.name} must be an integer, got {type(value).__name__} {value!r}'
        elif kind == 'bool':
            if not isinstance(value, bool):
                return f'{self.name} must be a bool, got {type(value).__name__} {value!r}'
            return None
        elif not isinstance(value, str):
            return f'{self.name} must be a string, got {type(value).__name__} {value!r}'
        if kind == 'string':
            if self.choices and value not in self.choices:
                return f'{self.name} must be one of {self.choices}, got {value!r}'
            return None
        if self.low is not None and value < self.low:
            return f'{self.name} must be >= {self.low:g}, got {value!r}'
        if self.high is not None and value > self.high:
            return f'{self.name} must be <= {self.high:g}, got {value!r}'
        return None

    def descriptor(self):
        """Return the rcl_interfaces ParameterDescriptor (imports rcl_interfaces)."""
        from rcl_interfaces.msg import (FloatingPointRange, IntegerRange,
                                        ParameterDescriptor, ParameterType)
        types = dict(bool=ParameterType.PARAMETER_BOOL, integer=ParameterType.PARAMETER_INTEGER,
                     double=ParameterType.PARAMETER_DOUBLE, string=ParameterType.PARAMETER_STRING)
        d = ParameterDescriptor(name=self.name, type=types[self.kind],
                                description=self.description, read_only=self.read_only)
        if self.choices:
            d.additional_constraints = 'one of: ' + ', '.join(self.choices)
        if self.low is not None and self.high is not None:
            if self.kind == 'double':
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
            elif self.kind == 'integer':
                d.integer_range = [IntegerRange(from_value=int(self.low),
                                                to_value=int(self.high), step=1)]
        elif self.low is not None or self.high is not None:
            d.additional_constraints = (f'>= {self.low:g}' if self.low is not None
                                        else f'<= {self.high:g}')
        return d


def defaults(specs: Iterable[ParamSpec]) -> dict[str, Value]:
    """Return name -> default of ``specs``."""
    return {s.name: s.default for s in specs}


def nest(values: Mapping[str, Value]) -> dict:
    """Turn dotted names into nested dicts (the ``--params-file`` YAML layout)."""
    out: dict = {}
    for name, value in values.items():
        d = out
        *path, leaf = name.split('.')
        for p in path:
            d = d.setdefault(p, {})
        d[leaf] = value
    return out


def params_yaml(nodes: Mapping[str, Mapping[str, Value]]) -> str:
    """Return a ``--params-file`` YAML for node name -> parameter values."""
    import yaml
    doc = {name: {'ros__parameters': nest(values)} for name, values in nodes.items()}
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)


class ParameterSet:
    """Declares ``specs`` on ``node`` and validates every change with ``build``.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : the node's parameters
    build : values (name -> value, all parameters) -> config object; raises ValueError with a
        reason when the combination is invalid
    apply : called with (config, changed names) after an accepted change (may be None)

    A parameter the node declared itself beforehand (e.g. ``profile``, whose value sets the
    other defaults) is not declared again but is validated like the others.

    Raises
    ------
    ValueError : the startup values (defaults, overrides, --params-file) are invalid
    """

    def __init__(self, node, specs: Iterable[ParamSpec],
                 build: Callable[[dict[str, Value]], Any],
                 apply: Callable[[Any, set[str]], None] | None = None) -> None:
        from rclpy.parameter import Parameter
        self._node = node
        self.specs = {s.name: s for s in specs}
        self._build = build
        self._apply = apply
        self.refusals = 0
        self.last_refusal = ''
        overrides = getattr(node, '_parameter_overrides', {})  # rclpy keeps no public view
        for spec in self.specs.values():
            given = overrides.get(spec.name)
            if (spec.kind == 'double' and given is not None
                    and given.type_ == Parameter.Type.INTEGER):
                overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE,
                                                 float(given.value))
        node.declare_parameters('', [(s.name, s.default, s.descriptor())
                                     for s in self.specs.values()
                                     if not node.has_parameter(s.name)])
        self.values: dict[str, Value] = {n: node.get_parameter(n).value for n in self.specs}
        for name, value in self.values.items():
            reason = self.specs[name].check(value)
            if reason:
                raise ValueError(reason)
        self.config = build(dict(self.values))
        self._pending: tuple[Any, dict[str, Value]] | None = None
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def validate(self, changes: Mapping[str, Any]) -> tuple[str | None, Any]:
        """Judge ``changes`` (name -> value) against the current values.

        Returns (reason, config): reason is None and config the new configuration when the
        change is acceptable, else a one-line reason and None.
        """
        for name, value in changes.items():
            spec = self.specs.get(name)
            if spec is None:
                continue  # not ours (e.g. use_sim_time): rclpy handles it
            if spec.read_only:
                return f'{name} is read-only (set it at start-up)', None
            reason = spec.check(value)
            if reason:
                return reason, None
        candidate = dict(self.values)
        candidate.update({n: (float(v) if self.specs[n].kind == 'double' else v)
                          for n, v in changes.items() if n in self.specs})
        try:
            return None, self._build(candidate)
        except ValueError as exc:
            return str(exc), None

    # rclpy callbacks -------------------------------------------------------------------

    def _pre_set(self, params: list) -> list:
        from rclpy.parameter import Parameter
        out = []
        for p in params:
            spec = self.specs.get(p.name)
            if (spec is not None and spec.kind == 'double'
                    and p.type_ == Parameter.Type.INTEGER):
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            out.append(p)
        reason, _ = self.validate({p.name: p.value for p in out})
        if reason:  # counted here: rclpy's own checks (range, type) run after this one
            self.refusals += 1
            self.last_refusal = reason
            self._node.get_logger().warning(f'parameter refused: {reason}')
        return out

    def _on_set(self, params: list):
        from rcl_interfaces.msg import SetParametersResult
        changes = {p.name: p.value for p in params}
        reason, config = self.validate(changes)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        self._pending = (config, {n: v for n, v in changes.items() if n in self.specs})
        return SetParametersResult(successful=True)

    def _post_set(self, params: list) -> None:
        if self._pending is None:
            return
        config, changes = self._pending
        self._pending = None
        self.values.update({n: (float(v) if self.specs[n].kind == 'double' else v)
                            for n, v in changes.items()})
        self.config = config
        if self._apply is not None and changes:
            self._apply(config, set(changes))
