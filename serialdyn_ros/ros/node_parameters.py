"""
Handle ``dynamics_node``'s parameters: declare the table, check, apply, ``values.*``.

:class:`NodeParameters` is mixed into :class:`serialdyn_ros.ros.dynamics_node.DynamicsNode`
and follows ros2/demos' ``set_parameters_callback.py``: every parameter of the table
(:func:`serialdyn_ros.ros.parameters.node_parameters`) is declared in ``__init__`` with a
typed descriptor; the pre-set callback stores integers given for doubles as doubles; the
on-set callback checks a change (each value with its spec, then ``values.*``, gravity and
``max_condition`` together on the model at the current state, see
:func:`serialdyn_ros.core.value_checks.try_values`) and the post-set callback applies it.

``values.<symbol>`` are the parameters of the model actually loaded: a reload (or a new
small arm from the topic) undeclares the symbols the new model does not have and declares
its new ones; the running values set by the user carry over where the symbol remains.
"""

from __future__ import annotations

from typing import List, Optional, Sequence

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from serialdyn_ros.core.control import broadcast_gains, EFFORT_LIMIT, TERM_LIMIT
from serialdyn_ros.core.value_checks import check_values
from serialdyn_ros.ros.parameters import (
    coerce_all, declare, Settings, VALUE_PREFIX, value_spec)
from serialdyn_ros.ros.runtime import Runtime, StartupError

#: parameters whose change is checked on the model (M, K, G at the current state)
MODEL_CHECKED = ('gravity', 'max_condition')


class NodeParameters:
    """Declare, check and apply the node's parameters (mixed into the node)."""

    def _declare_parameters(self) -> None:
        """Declare the table (typed) and check every value into the settings."""
        checked = {}
        for spec in self._table.specs.values():
            value = declare(self, spec)
            try:
                checked[spec.name] = spec.check(value)
            except ValueError as error:
                raise StartupError(f'parameter {spec.name}: {error}') from None
        self._table.apply(self._settings, checked)

    def _install_parameters(self, new: Runtime, old: Optional[Runtime]) -> str:
        """
        Declare ``values.*`` of the parameters ``new``'s model uses, check and apply them.

        At start-up (``old`` None) the values are the overrides (params file, ``-p``) or
        the description's defaults; on a reload the running values set by the user carry
        over where the new model uses the symbol, and the old model's other ``values.*``
        are undeclared.  Return '' or why the values (or gains) are refused (then nothing
        changed).
        """
        defaults = new.system.parameters
        used = new.used_parameters
        declared: List[str] = []
        if old is None:
            self._bypass_parameter_checks = True
            try:
                values = {}
                for name in used:
                    if self.has_parameter(VALUE_PREFIX + name):
                        continue
                    spec = value_spec(name, defaults[name])
                    self._table.add(spec)
                    declared.append(name)
                    values[name] = spec.check(declare(self, spec))
            except (ValueError, TypeError) as error:
                self._undeclare_values(declared)
                return f'invalid value: {error}'
            finally:
                self._bypass_parameter_checks = False
            user = {n: v for n, v in values.items() if v != float(defaults[n])}
            self._warn_unused_values(new)
        else:
            user = {n: v for n, v in self._user_values.items() if n in used}
            values = user
        reason = self._configure_law(new)
        if not reason:
            result = check_values(new.model, new.system, values, self._settings.gravity,
                                  new.state.q, self._settings.max_condition)
            reason = result.reason
        if reason:
            self._undeclare_values(declared)
            return reason
        new.use_model(result.model)
        self._log_new_warnings(new.system, result.system)
        if old is not None:
            self._redeclare_values(new, old)
        self._user_values = user
        return ''

    def _warn_unused_values(self, rt: Runtime) -> None:
        """Warn about ``values.*`` given (params file, -p) for symbols the model lacks."""
        given = [n[len(VALUE_PREFIX):] for n in getattr(self, '_parameter_overrides', {})
                 if n.startswith(VALUE_PREFIX)]
        unused = sorted(n for n in given if n not in rt.used_parameters)
        if unused:
            self.get_logger().warning(
                f'ignored values.{", values.".join(unused)}: the model {rt.system.name!r} '
                f'does not use {"them" if len(unused) > 1 else "it"} (its parameters: '
                f'{", ".join(rt.used_parameters)})')

    def _undeclare_values(self, names: Sequence[str]) -> None:
        for name in names:
            self._table.remove(VALUE_PREFIX + name)
            if self.has_parameter(VALUE_PREFIX + name):
                self.undeclare_parameter(VALUE_PREFIX + name)

    def _redeclare_values(self, new: Runtime, old: Runtime) -> None:
        """Undeclare the old model's other ``values.*``; declare the new one's at its values."""
        self._bypass_parameter_checks = True
        try:
            self._undeclare_values([n for n in old.used_parameters
                                    if n not in new.used_parameters])
            for name in new.used_parameters:
                full = VALUE_PREFIX + name
                spec = value_spec(name, new.system.parameters[name])
                self._table.add(spec)
                value = float(new.model.values[name])
                if self.has_parameter(full):
                    self.set_parameters([Parameter(full, Parameter.Type.DOUBLE, value)])
                else:
                    self._parameter_overrides.pop(full, None)
                    self.declare_parameter(full, value, spec.descriptor())
        finally:
            self._bypass_parameter_checks = False

    def _configure_law(self, rt: Runtime, settings: Optional[Settings] = None) -> str:
        """Give ``rt``'s law the gains and limits of ``settings``; '' or the refusal."""
        s = settings or self._settings
        try:
            rt.configure(s.kp_values, s.kd_values, s.max_condition, s.max_effort,
                         s.prediction_time)
            rt.law.latency_compensation = s.latency_compensation
            if s.control_law != 'collocated':
                rt.law.set_swing_damping(0.0, s.swing_cutoff)   # before leaving collocated
            rt.law.set_control_law(s.control_law)
            rt.law.set_vibration(s.vibration_gains, s.vibration_recenter,
                                 s.vibration_max_acceleration, s.vibration_max_offset)
            rt.law.set_swing_damping(s.swing_damping, s.swing_cutoff)
        except ValueError as error:
            return f'{error} (actuated joints: {", ".join(rt.actuated)})'
        rt.law.effort_limit, rt.law.term_limit = EFFORT_LIMIT, TERM_LIMIT
        return ''

    def pre_set_parameters_callback(self, params: List[Parameter]) -> List[Parameter]:
        """Store integers given for double parameters as doubles ('values.m6 3' is 3.0)."""
        return coerce_all(self._table.specs, params)

    def on_set_parameters_callback(self, params: List[Parameter]) -> SetParametersResult:
        """Check run-time parameter changes: all accepted (applied after) or one reason."""
        self._pending = None
        if self._bypass_parameter_checks:
            return SetParametersResult(successful=True)
        rt = self._rt
        try:
            checked = self._table.check_all(params)
            values = {n[len(VALUE_PREFIX):]: v for n, v in checked.items()
                      if n.startswith(VALUE_PREFIX)}
            settings = Settings(**vars(self._settings))
            self._table.apply(settings, checked)
            if rt is not None:
                missing = [n for n in values if n not in rt.used_parameters]
                if missing:
                    raise ValueError(f'values.{missing[0]}: not a parameter of the model '
                                     f'{rt.system.name!r}')
                for name in ('kp', 'kd'):
                    if name in checked:
                        broadcast_gains(checked[name], len(rt.actuated), name)
            check_swing_damping(settings, rt)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        result = None
        if rt is not None and (values or any(name in checked for name in MODEL_CHECKED)):
            result = check_values(rt.model, rt.system, values, settings.gravity, rt.state.q,
                                  settings.max_condition)
            if result.reason:
                return SetParametersResult(successful=False, reason=result.reason)
        self._pending = {'values': values, 'settings': settings, 'result': result, 'rt': rt}
        return SetParametersResult(successful=True)

    def post_set_parameters_callback(self, params: List[Parameter]) -> None:
        """Apply the parameters the on-set callback accepted."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        self._settings = pending['settings']
        self._user_values.update(pending['values'])
        rt, result = self._rt, pending['result']
        if rt is None:
            return
        if result is not None and rt is pending['rt']:
            rt.use_model(result.model)
            self._log_new_warnings(rt.system, result.system)
        self._configure_law(rt)

    def _log_new_warnings(self, before, after) -> None:
        """Log the description warnings that the new values brought."""
        for warning in sorted(set(after.warnings) - set(before.warnings)):
            self.get_logger().warning(warning)


def check_swing_damping(settings: Settings, rt: Optional[Runtime]) -> None:
    """Refuse ``swing_damping`` > 0 without the collocated law or modal coordinates."""
    if not settings.swing_damping > 0.0:
        return
    if settings.control_law != 'collocated':
        raise ValueError('swing_damping needs control_law collocated (it damps the large '
                         "arm's swing on the collocated law's servo)")
    if rt is not None and len(rt.model.coordinates) == len(rt.actuated):
        raise ValueError(f'swing_damping needs modal coordinates: {rt.system.name!r} has none')
