"""
Declare, check and apply the parameters of ``dynamics_node`` from one table.

Every parameter is one :class:`ParameterSpec`: name, type, default, description, read-only
flag and ranges (which give its typed ``ParameterDescriptor``, ``dynamic_typing`` off),
a *check* that turns a value into the setting it stands for (raising ``ValueError`` with
the reason) and the *setting* (attribute of :class:`Settings`) it is applied to.  The node
declares the table in ``__init__``, checks in its on-set callback and applies in its
post-set callback, as ros2/demos' ``set_parameters_callback.py`` does.

Integers given for a double parameter (``values.m6:=3``, ``kp: [100]`` in a params file)
are stored as doubles, an empty list as the parameter's array type (see
:func:`coerce_parameter`); a value without a type (NOT_SET, which would delete the
parameter) is refused by the typed descriptor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter

from serialdyn_ros.core.collocated import CONTROL_LAWS
from serialdyn_ros.core.control import DEFAULT_MAX_CONDITION, GAIN_LIMIT
from serialdyn_ros.core.queries import DEFAULT_MAX_POINTS as DEFAULT_MAX_TRAJECTORY_POINTS
from serialdyn_ros.core.route_choice import ROUTES
from serialdyn_ros.core.value_checks import (
    check_gravity, check_number, ValueCheckError, VALUE_LIMIT)
from serialdyn_ros.ros.common import (
    CHAIN_END_PARAMETERS, default_cache_dir, default_system_file, EXECUTORS)
from serialdyn_ros.ros.model_builder import (
    DEFAULT_MAX_COORDINATES, DEFAULT_RELOAD_TIMEOUT, DEFAULT_STARTUP_TIMEOUT)

VALUE_PREFIX = 'values.'
DEFAULT_KP = 100.0
DEFAULT_KD = 20.0
EXPORT_TERMS = ('M_cp', 'M_LS', 'M', 'G', 'K', 'B')
ALL_EXPORT_TERMS = ('M_cp', 'M_LS', 'M_L', 'M_S', 'M', 'C', 'G', 'K', 'B')
EXPORT_LEVELS = ('none', 'fast', 'full')
RELOAD_NOTE = ' Read-only: changes need a restart; ~/reload re-reads it.'

Type = Parameter.Type


def number(value: Any, name: str) -> float:
    """Return a finite number (ValueError otherwise)."""
    return check_number(value, name)


def numbers(value: Any, name: str) -> List[float]:
    """Return a number or a list of numbers as a list of finite floats."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [number(value, name)]
    if value is None:
        return []
    try:
        items = list(value)
    except TypeError:
        raise ValueError(f'{name} must be a number or a list of numbers') from None
    return [number(v, f'{name}[{i}]') for i, v in enumerate(items)]


def strings(value: Any, name: str) -> List[str]:
    """Return a list of strings (ValueError otherwise)."""
    if value is None:
        return []
    if isinstance(value, str) or not all(isinstance(v, str) for v in value):
        raise ValueError(f'{name} must be a list of strings')
    return list(value)


def _gains(name: str) -> Callable[[Any], List[float]]:
    def check(value: Any) -> List[float]:
        values = numbers(value, name)
        if not values:
            raise ValueError(f'{name} needs at least one value')
        bad = [v for v in values if not 0.0 <= v <= GAIN_LIMIT]
        if bad:
            raise ValueError(f'{name} must be in [0, {GAIN_LIMIT:g}], got {bad[0]:g}')
        return values
    return check


def _non_negative(name: str) -> Callable[[Any], float]:
    def check(value: Any) -> float:
        value = number(value, name)
        if value < 0.0:
            raise ValueError(f'{name} must be >= 0, got {value}')
        return value
    return check


def _prediction(value: Any) -> float:
    value = number(value, 'prediction_time')
    if not 0.0 <= value <= 0.1:
        raise ValueError(f'prediction_time must be in [0, 0.1] s, got {value}')
    return value


def _vibration_gains(value: Any) -> List[float]:
    values = numbers(value, 'vibration_damping')
    bad = [v for v in values if not 0.0 <= v <= GAIN_LIMIT]
    if bad:
        raise ValueError(f'vibration_damping must be in [0, {GAIN_LIMIT:g}], got {bad[0]:g}')
    return values


def _positive(name: str) -> Callable[[Any], float]:
    def check(value: Any) -> float:
        value = number(value, name)
        if not value > 0.0:
            raise ValueError(f'{name} must be > 0, got {value}')
        return value
    return check


def _condition_bound(value: Any) -> float:
    value = number(value, 'max_condition')
    if not value > 1.0:
        raise ValueError(f'max_condition must be > 1, got {value}')
    return value


def _level(value: Any) -> str:
    if value not in EXPORT_LEVELS:
        raise ValueError(f'export_simplify must be one of {", ".join(EXPORT_LEVELS)}, '
                         f'got {value!r}')
    return value


def _terms(value: Any) -> Tuple[str, ...]:
    names = strings(value, 'export_terms')
    bad = [n for n in names if n not in ALL_EXPORT_TERMS]
    if bad or not names:
        raise ValueError(f'export_terms must be a non-empty list of '
                         f'{", ".join(ALL_EXPORT_TERMS)}'
                         + (f'; unknown: {", ".join(bad)}' if bad else ''))
    return tuple(names)


def _gravity(value: Any) -> Optional[np.ndarray]:
    return check_gravity(numbers(value, 'gravity'))


def _bool(name: str) -> Callable[[Any], bool]:
    def check(value: Any) -> bool:
        if not isinstance(value, bool):
            raise ValueError(f'{name} must be a bool')
        return value
    return check


def _control_law(value: Any) -> str:
    if value not in CONTROL_LAWS:
        raise ValueError(f'control_law must be one of {", ".join(CONTROL_LAWS)}, '
                         f'got {value!r}')
    return value


def _executor(value: Any) -> str:
    if value not in EXECUTORS:
        raise ValueError(f'parameter executor: {value!r} is not one of {", ".join(EXECUTORS)}')
    return value


def _route(value: Any) -> str:
    if value not in ROUTES:
        raise ValueError(f'parameter route: {value!r} is not one of {", ".join(ROUTES)}')
    return value


def _identity(value: Any) -> Any:
    return value


@dataclass(frozen=True)
class ParameterSpec:
    """Describe one parameter: how it is declared, checked and applied."""

    name: str
    type: Parameter.Type
    default: Any
    description: str
    read_only: bool = False
    #: value -> setting (ValueError with the reason when refused)
    check: Callable[[Any], Any] = _identity
    #: attribute of :class:`Settings` that receives the checked value ('' = none)
    setting: str = ''
    integer_range: Optional[Tuple[int, int]] = None
    floating_point_range: Optional[Tuple[float, float]] = None
    constraints: str = ''

    def descriptor(self) -> ParameterDescriptor:
        """Return the typed descriptor (``dynamic_typing`` off)."""
        descriptor = ParameterDescriptor(
            name=self.name, type=self.type.value, description=self.description,
            read_only=self.read_only, dynamic_typing=False,
            additional_constraints=self.constraints)
        if self.integer_range is not None:
            low, high = self.integer_range
            descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
        if self.floating_point_range is not None:
            low, high = self.floating_point_range
            descriptor.floating_point_range = [FloatingPointRange(from_value=low,
                                                                  to_value=high)]
        return descriptor


def value_spec(symbol: str, default: float, current: Optional[float] = None) -> ParameterSpec:
    """Return the spec of ``values.<symbol>`` (a double; checked against the model)."""
    name = VALUE_PREFIX + symbol

    def check(value: Any) -> float:
        return check_number(value, name, VALUE_LIMIT)

    return ParameterSpec(
        name, Type.DOUBLE, float(default if current is None else current),
        f'Value of the description parameter {symbol!r} (default {default!r}, at most '
        f'+-{VALUE_LIMIT:g}); changeable at run time without re-deriving.', check=check)


def _spec(name: str, type_: Parameter.Type, default: Any, text: str, **kwargs) -> ParameterSpec:
    return ParameterSpec(name, type_, default, text, **kwargs)


def _chain_end(name: str) -> ParameterSpec:
    arm, _, end = name.partition('_arm_')
    return _spec(name, Type.STRING, '',
                 f"URDF link at the {end.split('_')[0]} of the {arm} arm's chain, for an arm "
                 "given by a URDF ('' = from system_file's section if it is URDF-based, else "
                 "the URDF's root link / the end of an unbranched chain)." + RELOAD_NOTE,
                 read_only=True)


def node_parameters() -> Tuple[ParameterSpec, ...]:
    """Return the table of ``dynamics_node``'s parameters (``values.*`` excepted)."""
    return (
        _spec('system_file', Type.STRING, default_system_file(),
              'System description YAML: an absolute path or package://<pkg>/<path>. '
              "Default: the package's config/mobile_manipulator.yaml." + RELOAD_NOTE,
              read_only=True),
        *(_spec(arm, Type.STRING, '',
                f'Inline YAML of the {arm} section, or URDF XML (text starting with "<"); '
                'when set it replaces the one in system_file.' + RELOAD_NOTE, read_only=True)
          for arm in ('large_arm', 'small_arm')),
        *(_chain_end(name) for name in CHAIN_END_PARAMETERS),
        _spec('small_arm_from_topic', Type.STRING, '',
              'Topic (std_msgs/String, transient local, e.g. /robot_description) whose URDF '
              'gives the small arm; each new message re-derives and swaps the model. "" = '
              'off. Read-only.', read_only=True),
        _spec('cache_dir', Type.STRING, default_cache_dir(),
              'Directory of the derived-model cache ("" = no cache).' + RELOAD_NOTE,
              read_only=True),
        _spec('route', Type.STRING, 'auto',
              'Evaluation route of the model: auto (the default: recursive for a rigid '
              'system of 7 or more coordinates, else expanded), expanded (the closed form of '
              "the whole chain), composed (each arm's own kernel, the coupling assembled at "
              'evaluation time), recursive (rigid chains: the recursive rigid-body algorithms '
              'as straight-line C, nothing derived) or measured (recursive as auto, else the '
              'faster of expanded and composed, measured at build time); the route used and '
              'why are in the log, /diagnostics and ~/describe; a route that cannot apply '
              'falls back to expanded with the reason.'
              + RELOAD_NOTE, read_only=True, check=_route,
              constraints='one of: ' + ', '.join(ROUTES)),
        _spec('command_joints', Type.STRING_ARRAY, [],
              'Joint order of ~/commands (default: the actuated joints in model order); '
              'every name must be actuated by the model. Read-only.', read_only=True,
              check=lambda v: strings(v, 'command_joints'), setting='command_joints'),
        _spec('qos_depth', Type.INTEGER, 100,
              'History depth of the subscriptions and publishers: joint_states that arrive '
              'while a callback runs wait in it (100 = 0.1 s at 1 kHz before one is lost). '
              'Read-only.', read_only=True, integer_range=(1, 10000)),
        _spec('gravity', Type.DOUBLE_ARRAY, [],
              'Gravity [gx, gy, gz] in m/s^2 (each within +-1000) overriding the '
              'description; [] = from the description (with the current values.*). '
              'Changeable at run time.', check=_gravity, setting='gravity'),
        _spec('kp', Type.DOUBLE_ARRAY, [DEFAULT_KP],
              f'Proportional gains (1/s^2, 0..{GAIN_LIMIT:g}): one per actuated joint in '
              'model order, or one for all. Changeable at run time.',
              check=_gains('kp'), setting='kp_values'),
        _spec('kd', Type.DOUBLE_ARRAY, [DEFAULT_KD],
              f'Derivative gains (1/s, 0..{GAIN_LIMIT:g}): one per actuated joint in model '
              'order, or one for all. Changeable at run time.',
              check=_gains('kd'), setting='kd_values'),
        _spec('publish_terms', Type.BOOL, True,
              'Publish M, C, G, K q and the coupling blocks (false: only the efforts).',
              check=_bool('publish_terms'), setting='publish_terms'),
        _spec('max_effort', Type.DOUBLE, 0.0,
              'Clamp each command to +-max_effort (N or N m); 0 = unlimited.',
              check=_non_negative('max_effort'), setting='max_effort'),
        _spec('state_timeout', Type.DOUBLE, 0.5,
              'Seconds without joint_states for an actuated joint after which one zero '
              'command is published and commanding stops until fresh states arrive; '
              '0 = never.', check=_non_negative('state_timeout'), setting='state_timeout'),
        _spec('prediction_time', Type.DOUBLE, 0.0,
              'Seconds ahead at which the law is evaluated: the measured state is '
              'propagated (second order, with the last efforts) and the reference sampled '
              'that much later. Half the command period compensates the zero-order hold of '
              'a sampled loop; 0 = the measured state.', check=_prediction,
              setting='prediction_time'),
        _spec('latency_compensation', Type.BOOL, False,
              "Also predict over the state's age (node clock - joint_states stamp, when the "
              'stamps are on the node clock: a free-running loop), so that the law acts on '
              'the state at the time its command does (up to 0.02 s in all).',
              check=_bool('latency_compensation'), setting='latency_compensation'),
        _spec('control_law', Type.STRING, 'exact',
              'exact: every joint follows its reference acceleration and the modal forces '
              "are cancelled from the measured modal state (needs a delay well below a "
              "millisecond on a light flexible arm); collocated: the large arm's joints use "
              'the inertia they present with the modes free and do not cancel measured '
              'modal forces, the small arm stays exact (a free-running loop with flexible '
              'links; serialdyn_ros.core.collocated). The same for rigid systems. '
              'Changeable at run time.', check=_control_law, setting='control_law',
              constraints='one of: ' + ', '.join(CONTROL_LAWS)),
        _spec('vibration_damping', Type.DOUBLE_ARRAY, [],
              "Inertial damping of the large arm's modes through the small arm "
              '(serialdyn_ros.core.vibration): gains in 1/s, one per modal coordinate of the '
              'large arm or one for all; [] or zeros = off. Changeable at run time.',
              check=_vibration_gains, setting='vibration_gains'),
        _spec('vibration_recenter_rate', Type.DOUBLE, 0.5,
              "Rate (1/s) at which the small arm's damping shift returns to its reference.",
              check=_non_negative('vibration_recenter_rate'), setting='vibration_recenter'),
        _spec('vibration_max_offset', Type.DOUBLE, 0.5,
              "Bound of the small arm's damping shift (rad or m).",
              check=_positive('vibration_max_offset'), setting='vibration_max_offset'),
        _spec('vibration_max_acceleration', Type.DOUBLE, 50.0,
              "Bound of the small arm's damping acceleration (rad/s^2 or m/s^2).",
              check=_positive('vibration_max_acceleration'),
              setting='vibration_max_acceleration'),
        _spec('swing_damping', Type.DOUBLE, 0.0,
              "Collocated law only: damping (1/s) of the large arm's slow swing on its "
              'servo, applied below swing_cutoff with the inertia its joints lack there '
              '(serialdyn_ros.core.collocated; about 2 x damping ratio x swing frequency); '
              '0 = off. Changeable at run time.',
              check=_non_negative('swing_damping'), setting='swing_damping'),
        _spec('swing_cutoff', Type.DOUBLE, 10.0,
              'Cut-off (rad/s) of the swing damping: well above the swing, well below the '
              'modes pinned at the joints.',
              check=_positive('swing_cutoff'), setting='swing_cutoff'),
        _spec('max_condition', Type.DOUBLE, DEFAULT_MAX_CONDITION,
              'Refuse to command when the condition number of M exceeds this.',
              check=_condition_bound, setting='max_condition'),
        _spec('export_simplify', Type.STRING, 'none',
              'Simplification of ~/export: none, fast or full (fast/full can take minutes).',
              check=_level, setting='export_level'),
        _spec('export_terms', Type.STRING_ARRAY, list(EXPORT_TERMS),
              'Terms returned by ~/export (M_cp, M_LS, M_L, M_S, M, C, G, K, B).',
              check=_terms, setting='export_terms'),
        _spec('executor', Type.STRING, 'events',
              "Executor of the node's callbacks: events (rclpy's EventsExecutor: the least "
              "time per message) or single_threaded (rclpy's default executor). Read-only.",
              read_only=True, check=_executor, constraints='one of: ' + ', '.join(EXECUTORS)),
        _spec('diagnostics_period', Type.DOUBLE, 1.0,
              'Seconds between /diagnostics messages. Read-only.', read_only=True,
              floating_point_range=(0.05, 60.0)),
        _spec('max_coordinates', Type.INTEGER, DEFAULT_MAX_COORDINATES,
              'Largest system (coordinates: joints and modal) the node derives; a larger '
              'one is refused before deriving, at start-up and on ~/reload (deriving and '
              'compiling grow steeply with the size); 0 = no limit. Applies to the next '
              'build.', integer_range=(0, 100000), check=int, setting='max_coordinates'),
        _spec('startup_timeout', Type.DOUBLE, DEFAULT_STARTUP_TIMEOUT,
              'Seconds the start-up may spend building the model (in a child process) '
              'before it is stopped and the node exits 1; 0 = no limit. Read-only.',
              read_only=True, check=_non_negative('startup_timeout'),
              setting='startup_timeout'),
        _spec('reload_timeout', Type.DOUBLE, DEFAULT_RELOAD_TIMEOUT,
              'Seconds a ~/reload (or a robot description from the topic) may spend '
              'building the new model (in a child process, while the running model keeps '
              'serving) before it is stopped and the old model kept; 0 = no limit.',
              check=_non_negative('reload_timeout'), setting='reload_timeout'),
        _spec('max_trajectory_points', Type.INTEGER, DEFAULT_MAX_TRAJECTORY_POINTS,
              'Most points of one trajectory: a ~/reference message or an '
              '~/inverse_dynamics request (a longer one is refused).',
              integer_range=(1, 1000000), check=int, setting='max_trajectory_points'),
    )


@dataclass
class Settings:
    """Hold the checked values of the run-time parameters (applied by the node)."""

    kp_values: List[float] = field(default_factory=lambda: [DEFAULT_KP])
    kd_values: List[float] = field(default_factory=lambda: [DEFAULT_KD])
    gravity: Optional[np.ndarray] = None
    max_effort: float = 0.0
    state_timeout: float = 0.5
    prediction_time: float = 0.0
    latency_compensation: bool = False
    control_law: str = 'exact'
    vibration_gains: List[float] = field(default_factory=list)
    vibration_recenter: float = 0.5
    vibration_max_offset: float = 0.5
    vibration_max_acceleration: float = 50.0
    swing_damping: float = 0.0
    swing_cutoff: float = 10.0
    max_condition: float = DEFAULT_MAX_CONDITION
    publish_terms: bool = True
    export_level: str = 'none'
    export_terms: Tuple[str, ...] = EXPORT_TERMS
    command_joints: List[str] = field(default_factory=list)
    max_trajectory_points: int = DEFAULT_MAX_TRAJECTORY_POINTS
    max_coordinates: int = DEFAULT_MAX_COORDINATES
    startup_timeout: float = DEFAULT_STARTUP_TIMEOUT
    reload_timeout: float = DEFAULT_RELOAD_TIMEOUT


class ParameterTable:
    """Index the specs by name and check/apply parameter lists with them."""

    def __init__(self, specs: Sequence[ParameterSpec]) -> None:
        """Keep ``specs`` (the static parameters); ``values.*`` are added per model."""
        self.specs: Dict[str, ParameterSpec] = {spec.name: spec for spec in specs}

    def add(self, spec: ParameterSpec) -> None:
        """Add (or replace) a spec."""
        self.specs[spec.name] = spec

    def remove(self, name: str) -> None:
        """Forget a spec (its parameter was undeclared)."""
        self.specs.pop(name, None)

    def check(self, name: str, value: Any) -> Any:
        """Return the setting of ``value`` for ``name`` (ValueError with the reason)."""
        spec = self.specs.get(name)
        if spec is None:
            raise ValueError(f'{name}: not a parameter of this node')
        return spec.check(value)

    def check_all(self, params: Sequence[Parameter]) -> Dict[str, Any]:
        """Return ``{name: setting}`` of every parameter (ValueError on the first refusal)."""
        return {param.name: self.check(param.name, param.value) for param in params}

    def apply(self, settings: Settings, checked: Dict[str, Any]) -> None:
        """Store the checked values in their settings."""
        for name, value in checked.items():
            spec = self.specs.get(name)
            if spec is not None and spec.setting:
                setattr(settings, spec.setting, value)


def declare(node, spec: ParameterSpec) -> Any:
    """Declare ``spec`` on ``node`` (typed, override coerced); return its value."""
    # rclpy keeps the --ros-args/params-file values here; there is no public way to
    # coerce them before the typed declaration refuses an integer for a double.
    overrides = getattr(node, '_parameter_overrides', None)
    override = overrides.get(spec.name) if overrides is not None else None
    empty = _is_empty_array(spec.default)
    if override is not None:
        override = coerce_parameter(override, spec.type)
        if override.type_ == spec.type and _is_empty_array(override.value):
            del overrides[spec.name]       # [] would be inferred as a byte array again
            empty = True
        else:
            overrides[spec.name] = override
            node.declare_parameter(spec.name, spec.type, spec.descriptor())
            return node.get_parameter(spec.name).value
    if empty:
        # rclpy infers a byte array from []: declare the type (writable), set [], then
        # give the parameter its own (maybe read-only) descriptor
        writable = spec.descriptor()
        writable.read_only = False
        node.declare_parameter(spec.name, spec.type, writable)
        node.set_parameters([Parameter(spec.name, spec.type, [])])
        node.set_descriptor(spec.name, spec.descriptor())
    else:
        node.declare_parameter(spec.name, spec.default, spec.descriptor())
    return node.get_parameter(spec.name).value


_ARRAYS = (Type.BYTE_ARRAY, Type.BOOL_ARRAY, Type.INTEGER_ARRAY, Type.DOUBLE_ARRAY,
           Type.STRING_ARRAY)


def _is_empty_array(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and not value


def coerce_parameter(param: Parameter, type_: Parameter.Type) -> Parameter:
    """
    Return ``param`` converted to ``type_`` where that loses nothing, else unchanged.

    An integer (array) for a double (array) becomes a double (array); an empty array of
    any type becomes an empty array of ``type_``.  Anything else is left for the typed
    descriptor to refuse.
    """
    value = param.value
    if param.type_ == type_:
        return param
    if type_ == Type.DOUBLE and param.type_ == Type.INTEGER:
        return Parameter(param.name, Type.DOUBLE, float(value))
    if type_ == Type.DOUBLE_ARRAY and param.type_ == Type.INTEGER_ARRAY:
        return Parameter(param.name, Type.DOUBLE_ARRAY, [float(v) for v in value])
    if type_ in _ARRAYS and param.type_ in _ARRAYS and len(value) == 0:
        return Parameter(param.name, type_, [])
    return param


def coerce_all(specs: Dict[str, ParameterSpec], params: List[Parameter]) -> List[Parameter]:
    """Coerce every parameter of ``params`` that has a spec (the pre-set callback)."""
    return [coerce_parameter(p, specs[p.name].type) if p.name in specs else p for p in params]


__all__ = ['coerce_all', 'coerce_parameter', 'declare', 'node_parameters', 'number',
           'numbers', 'ParameterSpec', 'ParameterTable', 'Settings', 'strings',
           'value_spec', 'ValueCheckError', 'VALUE_PREFIX']
