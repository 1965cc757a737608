r"""
Serve the dynamics at any state: ``~/compute_dynamics`` and ``~/inverse_dynamics``.

A thin message layer over :mod:`serialdyn_ros.core.queries` (names and numbers in, numpy
arrays out): :func:`fill_compute_dynamics` and :func:`fill_inverse_dynamics` turn a request
into a response with the model, solver and limits of a :class:`QueryContext`, and
:class:`DynamicsServices` registers both services with a service factory (the node's
service thread).  A bad
request is answered with ``success: false`` and the reason; an unexpected error too (the
service never raises into the executor).

================================  ===============================  =========================
Service                           Type                             Answer
================================  ===============================  =========================
``~/compute_dynamics``            ``serialdyn_interfaces/srv/      M, C, M_L/S, M_cp, G,
                                  ComputeDynamics``                K q, D q', M q'' + h
``~/inverse_dynamics``            ``serialdyn_interfaces/srv/      the trajectory with
                                  InverseDynamics``                efforts, modal q''
================================  ===============================  =========================

Matrices are ``std_msgs/Float64MultiArray`` row-major with ``layout.dim = [rows, cols]`` as
on the node's topics; the modal accelerations have ``dim = [points, modal]``.
"""

from __future__ import annotations

import array
from dataclasses import dataclass
import time
from typing import Any, Callable, Optional

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from serialdyn_ros.core.control import InverseDynamicsSolver
from serialdyn_ros.core.queries import (
    compute_dynamics, DEFAULT_MAX_POINTS, describe_defaulted, inverse_dynamics, QueryError)

COMPUTE_SERVICE = '~/compute_dynamics'
INVERSE_SERVICE = '~/inverse_dynamics'
MATRIX_TERMS = ('inertia', 'coriolis', 'inertia_load', 'inertia_coupling')
VECTOR_TERMS = ('gravity', 'stiffness_forces', 'damping_forces', 'generalized_forces')


@dataclass(frozen=True)
class QueryContext:
    """What a query is answered from: the node's current model and law settings."""

    model: Any
    solver: Optional[InverseDynamicsSolver] = None
    max_effort: float = 0.0
    max_points: int = DEFAULT_MAX_POINTS


def matrix_message(values: np.ndarray, labels=('rows', 'cols')) -> Float64MultiArray:
    """Return ``values`` (2-D) as a row-major Float64MultiArray with labelled dims."""
    values = np.asarray(values, dtype=float)
    rows, cols = values.shape
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=labels[0], size=rows, stride=rows * cols),
                      MultiArrayDimension(label=labels[1], size=cols, stride=cols)]
    msg.layout.data_offset = 0
    msg.data = array.array('d', np.ascontiguousarray(values).tobytes())
    return msg


def _doubles(values: np.ndarray) -> array.array:
    return array.array('d', np.ascontiguousarray(values, dtype=float).tobytes())


def _yield_gil() -> None:
    # Between two points: the state path (another thread of the node) waiting for the GIL
    # gets it now instead of after the 5 ms switch interval (measured: a 1 kHz I/O loop
    # beside 2000-point requests, median 526/s without, 706/s with; 848/s alone).
    time.sleep(0)


def _refuse(response, reason: str):
    response.success = False
    response.message = reason
    if hasattr(response, 'first_violation'):
        response.first_violation = -1
    return response


def fill_compute_dynamics(request, response, context: Optional[QueryContext]):
    """Fill a ComputeDynamics response for ``request`` (``context`` None: no model yet)."""
    if context is None:
        return _refuse(response, 'no model yet')
    state = request.state
    try:
        answer = compute_dynamics(context.model, list(state.name), state.position,
                                  state.velocity, request.accelerations, list(request.terms))
    except QueryError as error:
        return _refuse(response, str(error))
    response.coordinates = list(answer.coordinates)
    for name, value in answer.terms.items():
        if name in MATRIX_TERMS:
            setattr(response, name, matrix_message(value))
        else:
            setattr(response, name, _doubles(value))
    response.success = True
    response.message = describe_defaulted(answer.defaulted)
    return response


def fill_inverse_dynamics(request, response, context: Optional[QueryContext]):
    """Fill an InverseDynamics response for ``request`` (``context`` None: no model yet)."""
    if context is None:
        return _refuse(response, 'no model yet')
    trajectory = request.trajectory
    points = trajectory.points
    if len(points) > context.max_points:  # before touching the points
        return _refuse(response, f'trajectory: {len(points)} points, more than '
                                 f'max_trajectory_points ({context.max_points})')
    try:
        answer = inverse_dynamics(
            context.model, list(trajectory.joint_names), [p.positions for p in points],
            [p.velocities for p in points], [p.accelerations for p in points],
            max_effort=context.max_effort, max_points=context.max_points,
            solver=context.solver, pause=_yield_gil)
    except QueryError as error:
        return _refuse(response, str(error))
    out = response.trajectory
    out.header = trajectory.header
    out.joint_names = list(trajectory.joint_names)
    out.points = list(points)
    for point, efforts in zip(out.points, answer.efforts):
        point.effort = _doubles(efforts)
    response.modal_coordinates = list(answer.modal_coordinates)
    response.modal_accelerations = matrix_message(
        answer.modal_accelerations.reshape(len(points), len(answer.modal_coordinates)),
        ('points', 'modal'))
    response.max_effort = answer.max_effort
    response.first_violation = answer.first_violation
    response.success = True
    notes = [describe_defaulted(answer.defaulted)]
    if answer.first_violation >= 0:
        notes.append(f'point {answer.first_violation} exceeds max_effort '
                     f'{answer.max_effort:g}')
    response.message = '; '.join(n for n in notes if n)
    return response


class DynamicsServices:
    """Register ``~/compute_dynamics`` and ``~/inverse_dynamics`` with a service factory."""

    def __init__(self, create_service: Callable[..., Any],
                 context: Callable[[], Optional[QueryContext]], logger: Any) -> None:
        """
        Create both services with ``create_service(srv_type, name, callback)``.

        ``create_service`` is e.g. a :class:`~serialdyn_ros.ros.service_thread.
        CallbackGroupThread`'s (the services then run in that thread, never on the state
        path) or a node's.  ``context()`` returns the current :class:`QueryContext` (None
        without a model); it is called once per request, so a request is answered from one
        model even if the node swaps models meanwhile.  The owner of ``create_service``
        destroys the services.
        """
        from serialdyn_interfaces.srv import ComputeDynamics, InverseDynamics

        self._context = context
        self._logger = logger
        self.compute = create_service(ComputeDynamics, COMPUTE_SERVICE,
                                      self.compute_dynamics_callback)
        self.inverse = create_service(InverseDynamics, INVERSE_SERVICE,
                                      self.inverse_dynamics_callback)

    def _answer(self, fill, request, response):
        try:
            return fill(request, response, self._context())
        except Exception as error:  # noqa: B902 - answer, never raise into the executor
            self._logger.error(f'{fill.__name__}: {type(error).__name__}: {error}',
                               throttle_duration_sec=5.0)
            return _refuse(response, f'internal error: {type(error).__name__}: {error}')

    def compute_dynamics_callback(self, request, response):
        """Answer ~/compute_dynamics."""
        return self._answer(fill_compute_dynamics, request, response)

    def inverse_dynamics_callback(self, request, response):
        """Answer ~/inverse_dynamics."""
        return self._answer(fill_inverse_dynamics, request, response)
