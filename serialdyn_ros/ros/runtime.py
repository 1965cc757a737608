"""
Hold everything ``dynamics_node`` derives from one description; replaced whole on reload.

A :class:`Runtime` owns the numeric model, the merged joint state
(:class:`serialdyn_ros.core.joint_state.JointStateMerger`), the control law
(:class:`serialdyn_ros.core.control.ComputedTorque`), the reference
(:class:`serialdyn_ros.ros.reference.ReferenceTracker`) and the preallocated output
messages.  It is built on the thread that derives the model and then only read or used by
the executor thread.
"""

from __future__ import annotations

import array
import threading
import time
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np
from sensor_msgs.msg import JointState

from serialdyn_ros.core.control import ComputedTorque, DEFAULT_MAX_CONDITION
from serialdyn_ros.core.description import System
from serialdyn_ros.core.evaluate import NumericModel
from serialdyn_ros.core.joint_state import JointStateMerger
from serialdyn_ros.core.pipeline import BuildReport
from serialdyn_ros.core.value_checks import used_parameters
from serialdyn_ros.ros.common import ArrayMessage, document_hash, SerializedTemplate
from serialdyn_ros.ros.reference import ReferenceTracker


class StartupError(RuntimeError):
    """Report a configuration the node cannot start with (the message says why)."""


class Runtime:
    """Hold the model, state, law, reference and messages of one description."""

    def __init__(self, doc: Dict[Any, Any], system: System, model: NumericModel,
                 report: BuildReport, command_joints: List[str], load_seconds: float,
                 cache_dir: str) -> None:
        """Index the coordinates, preallocate the messages and the merged state."""
        self.doc = doc
        self.system = system
        self.model = model
        self.load_seconds = load_seconds
        self.loaded_at = time.time()
        self.cache_dir = cache_dir
        self.description_hash = document_hash(doc)
        self.report = report
        self.build_seconds = dict(report.seconds)
        self.derivation_seconds = report.derivation_seconds
        self.cache_status = report.cache_status
        self.cache_note = report.cache_note
        self.coordinates = tuple(model.coordinates)
        self.actuated = tuple(model.actuated)
        n = len(self.coordinates)
        self.size = n
        self.index = {name: i for i, name in enumerate(self.coordinates)}
        self.modal = tuple(c for c in self.coordinates if c not in set(self.actuated))
        #: the parameters the description's expressions use (declared as ``values.*``)
        self.used_parameters = used_parameters(system)
        self.large = tuple(system.large_arm.coordinate_names)
        self.small = tuple(system.small_arm.coordinate_names)
        if not command_joints:
            command_joints = list(self.actuated)
        unknown = [j for j in command_joints if j not in self.actuated]
        if unknown:
            raise StartupError(
                f'command_joints: {", ".join(unknown)} not actuated by the model '
                f'{system.name!r} (actuated joints: {", ".join(self.actuated)})')
        if len(set(command_joints)) != len(command_joints):
            raise StartupError('command_joints: names must be unique')
        self.command_joints = tuple(command_joints)
        actuated_pos = {name: i for i, name in enumerate(self.actuated)}
        self.command_index = np.array([actuated_pos[j] for j in self.command_joints], dtype=int)
        self.command_sel = (slice(None) if self.command_joints == self.actuated
                            else self.command_index)
        self.state = JointStateMerger(self.coordinates, self.actuated)
        self.reference = ReferenceTracker(self.actuated)
        self.law = ComputedTorque(model, [0.0], [0.0], DEFAULT_MAX_CONDITION)
        # preallocated outputs
        n_large, n_small = len(self.large), len(self.small)
        self.out_inertia = ArrayMessage((n, n))
        self.out_coriolis = ArrayMessage((n, n))
        self.out_gravity = ArrayMessage((n,))
        self.out_stiffness = ArrayMessage((n,))
        self.out_damping = ArrayMessage((n,))
        self.out_load = ArrayMessage((n_large, n_large))
        self.out_coupling = ArrayMessage((n_large, n_small))
        self.term_outputs = (self.out_inertia, self.out_coriolis, self.out_gravity,
                             self.out_stiffness, self.out_load, self.out_coupling,
                             self.out_damping)
        self.out_commands = ArrayMessage((len(self.command_joints),), label='joints')
        torque = JointState()
        torque.name = list(self.actuated)
        torque.effort = array.array('d', bytes(8 * len(self.actuated)))
        self.out_torque = SerializedTemplate(torque, ['effort'], stamp=True)
        self.export_cache: Dict[Tuple[Tuple[str, ...], str], str] = {}
        self.export_lock = threading.Lock()

    def use_model(self, model: NumericModel) -> None:
        """Switch to ``model`` (the same system with other values or gravity)."""
        self.law.use_model(model)
        self.model = model

    @property
    def ready(self) -> bool:
        """Return True once every actuated joint has been received."""
        return self.state.ready

    def configure(self, kp: Sequence[float], kd: Sequence[float], max_condition: float,
                  max_effort: float, prediction_time: float) -> None:
        """Set the law's gains and limits (ValueError if the gains do not fit the joints)."""
        self.law.set_gains(kp, kd)
        self.law.max_condition = max_condition
        self.law.max_effort = max_effort
        self.law.prediction_time = prediction_time

    def torque_message(self, tau: np.ndarray, sec: int, nanosec: int) -> Any:
        """Return the ``~/computed_torque`` JointState (bytes or message) for ``tau``."""
        out = self.out_torque
        if out.ok:
            np.copyto(out.views['effort'], tau)
            out.set_stamp(sec, nanosec)
            return out.payload()
        msg = out.msg
        msg.effort = array.array('d', np.asarray(tau, dtype=float).tobytes())
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return msg

    def coordinates_document(self) -> Dict[str, Any]:
        """Return the coordinate order and roles (published on ``~/coordinates``)."""
        return {'system': self.system.name, 'coordinates': list(self.coordinates),
                'actuated': list(self.actuated), 'modal': list(self.modal),
                'command_joints': list(self.command_joints),
                'large_coordinates': list(self.large), 'small_coordinates': list(self.small),
                'inertia_load': {'rows': list(self.large), 'cols': list(self.large)},
                'inertia_coupling': {'rows': list(self.large), 'cols': list(self.small)}}
