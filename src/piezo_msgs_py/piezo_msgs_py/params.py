"""ROS parameters of the suite's nodes, declared from specs and validated in one place.

Every node describes its parameters as a tuple of :class:`ParamSpec` (name, default, unit,
range, read-only, allowed strings, a rule involving other parameters) and hands them to
:class:`ParameterSet` together with a ``build`` function that turns the full name -> value
mapping into the core's validated dataclasses (``StageParams``, ``AdaptiveDitherParams``,
``PidGains``, ``DitherParams`` ..., which raise ``ValueError`` with a reason).
:meth:`ParameterSet.validate` is the one place a value is judged:

1. type: a double parameter accepts an INTEGER (``ros2 param set /node k_p 100``) and a STRING
   that reads as a finite number (``ros2 param set /node amplitude 5e-05``: the CLI reads its
   argument as YAML, where a float needs a dot, so ``5e-05`` arrives as a string) and stores
   the double (converted before rclpy's own checks, so the stored type never changes); a
   string that is no number is refused saying so; any other type mismatch is refused;
2. read-only, finite, range and allowed strings (the descriptor shows the same range, so
   ``ros2 param describe`` tells the user; a bound may be open, e.g. below half the command
   rate, and the descriptor then shows the largest value accepted);
3. consistency: ``build`` on the candidate values (e.g. ``a_min > a_max``, unknown waveform;
   such rules are named in the descriptor's ``additional_constraints``, ``ParamSpec.constraint``).

A bound or default that follows a read-only parameter (a frequency below half
``command_rate_hz``) is a spec with ``derive``: :class:`ParameterSet` declares the other
parameters first and then the derived ones from their start-up values, so the descriptor
shows the range the value can actually take (:func:`resolve` does the same without a node).

A refusal returns ``SetParametersResult(successful=False, reason=...)`` with this module's
reason (the node's ``set_parameters_atomically``, which the SetParameters services call, is
wrapped so that rclpy's own descriptor checks, with their generic messages, come after ours),
changes nothing and is counted (``refusals``, reported in /diagnostics). An accepted change is
applied by the node's ``apply(config, changed_names)`` in rclpy's post-set callback, i.e.
between two callbacks of the executor: it takes effect on the next command period.

This module imports rclpy only inside :class:`ParameterSet` (the specs are plain data).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
import math
import re
from typing import Any

Value = bool | int | float | str

_NUMBER = re.compile(r'[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?')
"""A decimal number as typed (``5e-05``, ``-1.5E3``, ``.5``, ``100``): what a double
parameter accepts as a string (no ``nan``/``inf`` words, no blanks, no underscores)."""


def parse_double(name: str, value: Any) -> tuple[float | None, str | None]:
    """Return (value as a float, None) for a double parameter, or (None, reason).

    Accepts floats, integers (not bools) and strings that read as a decimal number
    (:data:`_NUMBER`); the result must be finite.
    """
    if isinstance(value, str):
        text = value.strip()
        if not _NUMBER.fullmatch(text):
            return None, (f'{name} must be a double: {value!r} is not a number (write it as '
                          'e.g. 5e-05, 0.00005 or 100)')
        value = float(text)
    elif isinstance(value, bool) or not isinstance(value, (int, float)):
        return None, f'{name} must be a double, got {type(value).__name__} {value!r}'
    value = float(value)
    if not math.isfinite(value):
        return None, f'{name} must be finite, got {value!r}'
    return value, None


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter.

    Attributes
    ----------
    name : parameter name (dots nest in YAML: ``x.M``)
    default : default value; its Python type sets the ROS type (bool, int, float, str)
    description : meaning with the SI unit in brackets
    low, high : range (None: unbounded on that side; only checked then); inclusive unless
        ``low_open`` / ``high_open`` (then the descriptor shows the nearest accepted double)
    read_only : True where a live change is unsafe or meaningless (structure, mode)
    choices : allowed strings (string parameters)
    constraint : a rule the range cannot show, naming the other parameters it involves
        (``a_min <= a_max``); in the descriptor's ``additional_constraints`` and in refusals
    derive : for a bound or default that follows other parameters: ``derive(spec, values)``
        returns the spec to declare, ``values`` being the start-up values of the parameters
        without ``derive`` (:func:`resolve`); the spec as written holds the defaults' case
    """

    name: str
    default: Value
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()
    low_open: bool = False
    high_open: bool = False
    constraint: str = ''
    derive: Callable[['ParamSpec', Mapping[str, Value]], 'ParamSpec'] | None = None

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

    def coerce(self, value: Any) -> Any:
        """``value`` as this parameter stores it: a double parameter's integer or numeric
        string becomes its float; anything else (also a value :meth:`check` refuses) is
        returned unchanged."""
        if self.kind == 'double':
            number, _ = parse_double(self.name, value)
            if number is not None:
                return number
        return value

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is refused for this parameter, or None if it is acceptable.

        Integers and strings that read as a finite number are acceptable for doubles
        (converted, :func:`parse_double`); bools are not numbers here.
        """
        kind = self.kind
        if kind == 'double':
            value, reason = parse_double(self.name, value)
            if reason:
                return reason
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
        note = f' ({self.constraint})' if self.constraint else ''  # an open bound's rule
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return (f'{self.name} must be > {self.low:g}{note}, got {value!r}' if self.low_open
                    else f'{self.name} must be >= {self.low:g}, got {value!r}')
        if self.high is not None and (value >= self.high if self.high_open
                                      else value > self.high):
            return (f'{self.name} must be < {self.high:g}{note}, got {value!r}'
                    if self.high_open else f'{self.name} must be <= {self.high:g}, got {value!r}')
        return None

    def bounds(self) -> tuple[float | None, float | None]:
        """The smallest and largest accepted values (an open bound's nearest double inside;
        an integer's nearest integer inside), as the descriptor shows them."""
        low, high = self.low, self.high
        if self.kind == 'integer':
            if low is not None:
                low = math.floor(low) + 1 if self.low_open else math.ceil(low)
            if high is not None:
                high = math.ceil(high) - 1 if self.high_open else math.floor(high)
            return low, high
        if low is not None and self.low_open:
            low = math.nextafter(low, math.inf)
        if high is not None and self.high_open:
            high = math.nextafter(high, -math.inf)
        return low, high

    def descriptor(self):
        """Return the rcl_interfaces ParameterDescriptor (imports rcl_interfaces)."""
        from rcl_interfaces.msg import (
            FloatingPointRange,
            IntegerRange,
            ParameterDescriptor,
            ParameterType,
        )
        types = dict(bool=ParameterType.PARAMETER_BOOL, integer=ParameterType.PARAMETER_INTEGER,
                     double=ParameterType.PARAMETER_DOUBLE, string=ParameterType.PARAMETER_STRING)
        d = ParameterDescriptor(name=self.name, type=types[self.kind],
                                description=self.description, read_only=self.read_only)
        extra = []
        if self.choices:
            extra.append('one of: ' + ', '.join(self.choices))
        low, high = self.bounds()
        if low is not None and high is not None:
            if self.kind == 'double':
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(low), to_value=float(high), step=0.0)]
            elif self.kind == 'integer':
                d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                step=1)]
        elif low is not None or high is not None:
            extra.append(f'>= {low:g}' if low is not None else f'<= {high:g}')
        if self.constraint:
            extra.append(self.constraint)
        d.additional_constraints = '; '.join(extra)
        return d


def resolve(specs: Iterable[ParamSpec],
            values: Mapping[str, Value] | None = None) -> tuple[ParamSpec, ...]:
    """Return ``specs`` with every derived spec (``derive``) worked out from ``values`` (the
    start-up values of the parameters without ``derive``; the defaults of those in ``specs``
    where not given), in the same order."""
    specs = tuple(specs)
    base = {s.name: s.default for s in specs if s.derive is None}
    base.update(values or {})
    return tuple(s.derive(s, base) if s.derive is not None else s for s in specs)


def defaults(specs: Iterable[ParamSpec]) -> dict[str, Value]:
    """Return name -> default of ``specs`` (derived ones at the other defaults)."""
    return {s.name: s.default for s in resolve(specs)}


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
    specs : the node's parameters (derived ones are declared after the others, from their
        start-up values: :func:`resolve`)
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
        specs = tuple(specs)
        self._node = node
        self._build = build
        self._apply = apply
        self.refusals = 0
        self.last_refusal = ''
        self.values: dict[str, Value] = {}
        resolved = self._declare([s for s in specs if s.derive is None])
        resolved.update(self._declare(resolve(
            [s for s in specs if s.derive is not None and s.name not in resolved],
            dict(self.values))))
        resolved = {s.name: resolved[s.name] for s in specs}
        self.specs = resolved
        self.values = {n: self.values[n] for n in resolved}
        self.config = build(dict(self.values))
        self._pending: tuple[Any, dict[str, Value]] | None = None
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)
        # the SetParameters services (ros2 param set/load) call set_parameters_atomically:
        # judged here first, so that a refusal carries this module's reason, not the generic
        # one of rclpy's descriptor check (which runs before any callback)
        self._rclpy_set_atomically = node.set_parameters_atomically
        node.set_parameters_atomically = self.set_parameters_atomically

    def _declare(self, specs: Iterable[ParamSpec]) -> dict[str, ParamSpec]:
        """Declare ``specs`` (start-up overrides converted as a set would be), check them."""
        from rclpy.parameter import Parameter
        node = self._node
        specs = {s.name: s for s in specs}
        overrides = getattr(node, '_parameter_overrides', {})  # rclpy keeps no public view
        for spec in specs.values():
            given = overrides.get(spec.name)
            if (spec.kind == 'double' and given is not None
                    and given.type_ in (Parameter.Type.INTEGER, Parameter.Type.STRING)):
                reason = spec.check(given.value)
                if reason:
                    raise ValueError(reason)
                overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE,
                                                 spec.coerce(given.value))
        node.declare_parameters('', [(s.name, s.default, s.descriptor())
                                     for s in specs.values() if not node.has_parameter(s.name)])
        for name, spec in specs.items():
            value = node.get_parameter(name).value
            reason = spec.check(value)
            if reason:
                raise ValueError(reason)
            self.values[name] = spec.coerce(value)
        return specs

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
        candidate.update({n: self.specs[n].coerce(v) for n, v in changes.items()
                          if n in self.specs})
        try:
            return None, self._build(candidate)
        except ValueError as exc:
            return str(exc), None

    def set_parameters_atomically(self, parameter_list: list):
        """The node's ``set_parameters_atomically`` (what the SetParameters services call):
        refused here with this module's reason (counted), else rclpy's own."""
        from rcl_interfaces.msg import SetParametersResult
        reason, _ = self.validate({p.name: p.value for p in parameter_list})
        if reason:
            self._refused(reason)
            return SetParametersResult(successful=False, reason=reason)
        return self._rclpy_set_atomically(parameter_list)

    def _refused(self, reason: str) -> None:
        self.refusals += 1
        self.last_refusal = reason
        self._node.get_logger().warning(f'parameter refused: {reason}')

    # rclpy callbacks -------------------------------------------------------------------

    def _pre_set(self, params: list) -> list:
        from rclpy.parameter import Parameter
        out = []
        for p in params:
            spec = self.specs.get(p.name)
            if (spec is not None and spec.kind == 'double'
                    and p.type_ in (Parameter.Type.INTEGER, Parameter.Type.STRING)
                    and spec.check(p.value) is None):
                p = Parameter(p.name, Parameter.Type.DOUBLE, spec.coerce(p.value))
            out.append(p)
        reason, _ = self.validate({p.name: p.value for p in out})
        if reason:  # counted here: rclpy's own checks (range, type) run after this one
            self._refused(reason)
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
        self.values.update({n: self.specs[n].coerce(v) for n, v in changes.items()})
        self.config = config
        if self._apply is not None and changes:
            lock = getattr(self._node, 'lock', None)  # a GraphNode's paced thread may run
            if lock is None:
                self._apply(config, set(changes))
            else:
                with lock:
                    self._apply(config, set(changes))
