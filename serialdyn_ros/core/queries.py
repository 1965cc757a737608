r"""
Answer dynamics queries at arbitrary states: the terms at one state, inverse dynamics along a
trajectory.

The plant is

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + K q + D \dot q + G(q) = B \tau ,

with :math:`h = C \dot q + K q + D \dot q + G` the model's ``evaluate(q, qd).tau``.  This
module is the ROS-free part of ``dynamics_node``'s services ``~/compute_dynamics`` and
``~/inverse_dynamics`` (:mod:`serialdyn_ros.ros.dynamics_services` converts the messages):
names and numbers in, numpy arrays out, every refusal a :class:`QueryError` whose message is
the reason the service returns with ``success: false``.

:func:`compute_dynamics` evaluates the terms at one state given by name.
:func:`inverse_dynamics` solves, point by point, the node's computed-torque law without
feedback (:math:`a_r = \ddot q_{d}`, the point's accelerations) with
:class:`~serialdyn_ros.core.control.InverseDynamicsSolver`: the joint efforts and the
modal accelerations.

=====================  ==========  ====================================================
Symbol                 Shape       Meaning
=====================  ==========  ====================================================
``names``              k           the request's coordinate names (any order)
``coordinates``        N           the model's coordinate order (of every output)
``M``, ``C``           N x N       inertia and Coriolis matrices
``inertia_load``       nL x nL     :math:`M_{L/S}`, the small arm's load on the large arm
``inertia_coupling``   nL x nS     :math:`M_{cp}`
``G``, ``K q``         N           gravity and stiffness forces
``D qd``               N           damping forces (zero for a model without damping)
``generalized``        N           :math:`M \ddot q + h`
``efforts``            P x k       joint efforts along the trajectory, in ``names`` order
``modal_acc``          P x n_f     accelerations of the modal coordinates
=====================  ==========  ====================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from .control import actuated_indices, InverseDynamicsSolver, SingularityError

#: Inputs beyond this magnitude (m, rad, per second, per second squared, modal units) are
#: refused: no robot gets there, and their squares overflow the terms (as on joint_states).
VALUE_LIMIT = 1e6

#: The terms :func:`compute_dynamics` can fill, by the response field name.
TERM_NAMES = ('inertia', 'coriolis', 'inertia_load', 'inertia_coupling', 'gravity',
              'stiffness_forces', 'damping_forces', 'generalized_forces')

#: Default bound on the number of trajectory points of one request.
DEFAULT_MAX_POINTS = 10000


class QueryError(ValueError):
    """Refuse a query; the message is the reason (returned with ``success: false``)."""


@dataclass(frozen=True)
class StateMap:
    """Map a request's names onto the model's coordinates."""

    index: np.ndarray
    defaulted: Tuple[str, ...]


@dataclass(frozen=True)
class DynamicsAnswer:
    """Hold the terms at one state (only those asked for), in model coordinate order."""

    coordinates: Tuple[str, ...]
    terms: Dict[str, np.ndarray]
    defaulted: Tuple[str, ...]


@dataclass(frozen=True)
class TrajectoryAnswer:
    """Hold the inverse dynamics along a trajectory."""

    efforts: np.ndarray
    modal_coordinates: Tuple[str, ...]
    modal_accelerations: np.ndarray
    max_effort: float
    first_violation: int
    defaulted: Tuple[str, ...]


def map_names(coordinates: Sequence[str], actuated: Sequence[str],
              names: Sequence[str], what: str = 'state.name') -> StateMap:
    """
    Return where each name goes in the model order, or raise :class:`QueryError`.

    Every actuated joint must be named; unnamed (modal) coordinates are listed in
    ``defaulted`` (their value is 0).  Unknown and duplicate names are refused.
    """
    names = [str(n) for n in names]
    position = {name: i for i, name in enumerate(coordinates)}
    unknown = [n for n in names if n not in position]
    if unknown:
        raise QueryError(f'{what}: unknown coordinate(s) {", ".join(map(repr, unknown))} '
                         f'(the model has {", ".join(coordinates)})')
    seen = set()
    duplicates = sorted({n for n in names if n in seen or seen.add(n)})
    if duplicates:
        raise QueryError(f'{what}: duplicate name(s) {", ".join(map(repr, duplicates))}')
    missing = [j for j in actuated if j not in seen]
    if missing:
        raise QueryError(f'{what}: missing joint(s) {", ".join(missing)} '
                         f'(every actuated joint is required: {", ".join(actuated)})')
    defaulted = tuple(c for c in coordinates if c not in seen)
    return StateMap(np.array([position[n] for n in names], dtype=int), defaulted)


def as_values(values: Sequence[float], count: int, what: str, names: Sequence[str],
              optional: bool = True) -> Optional[np.ndarray]:
    """
    Return ``values`` as ``count`` finite floats within :data:`VALUE_LIMIT`.

    With ``optional`` an empty sequence gives None (= zero); otherwise, and for any other
    length, a :class:`QueryError` names the field.
    """
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size == 0 and optional and count:
        return None
    if arr.size != count:
        raise QueryError(f'{what} has {arr.size} values, expected '
                         + (f'0 or {count}' if optional else f'{count}')
                         + ' (one per name)')
    bad = np.flatnonzero(~(np.abs(arr) <= VALUE_LIMIT))
    if bad.size:
        i = int(bad[0])
        label = f' ({names[i]})' if i < len(names) else ''
        kind = 'not finite' if not np.isfinite(arr[i]) else f'beyond +-{VALUE_LIMIT:g}'
        raise QueryError(f'{what}[{i}]{label} is {kind}: {float(arr[i])!r}')
    return arr


def check_terms(terms: Sequence[str]) -> Tuple[str, ...]:
    """Return the asked-for term names (empty = all) or raise on an unknown one."""
    asked = tuple(str(t) for t in terms)
    unknown = [t for t in asked if t not in TERM_NAMES]
    if unknown:
        raise QueryError(f'terms: unknown term(s) {", ".join(map(repr, unknown))} '
                         f'(known: {", ".join(TERM_NAMES)})')
    return asked or TERM_NAMES


def _scatter(values: Optional[np.ndarray], index: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(size)
    if values is not None:
        out[index] = values
    return out


def _damping_forces(model, qd: np.ndarray) -> np.ndarray:
    damping = getattr(model, 'damping_matrix', None)
    if damping is None:
        return np.zeros(model.size)
    return np.asarray(damping(), dtype=float) @ qd


def _check_finite(arrays: Dict[str, np.ndarray]) -> None:
    for name, value in arrays.items():
        if not np.all(np.isfinite(value)):
            raise QueryError(f'{name} is not finite at this state (values too large for the '
                             'model); nothing returned')


def compute_dynamics(model, names: Sequence[str], positions: Sequence[float],
                     velocities: Sequence[float] = (), accelerations: Sequence[float] = (),
                     terms: Sequence[str] = ()) -> DynamicsAnswer:
    """
    Return the asked-for terms at the state given by name.

    ``model`` is a numeric model (``coordinates``, ``actuated``, ``size``,
    ``evaluate(q, qd, qdd)``, ``blocks(q)``).  ``velocities`` and ``accelerations`` are in
    ``names`` order, empty for zero.  Raise :class:`QueryError` with the reason for a
    missing joint, an unknown or duplicate name, a wrong length, a non-finite or
    out-of-range value or an unknown term.
    """
    wanted = check_terms(terms)
    names = [str(n) for n in names]
    mapping = map_names(model.coordinates, model.actuated, names)
    count = len(names)
    pos = as_values(positions, count, 'state.position', names, optional=False)
    vel = as_values(velocities, count, 'state.velocity', names)
    acc = as_values(accelerations, count, 'accelerations', names)
    n = model.size
    q = _scatter(pos, mapping.index, n)
    qd = _scatter(vel, mapping.index, n)
    qdd = None if acc is None else _scatter(acc, mapping.index, n)
    data = model.evaluate(q, qd, qdd)
    out: Dict[str, np.ndarray] = {}
    for name in wanted:
        if name == 'inertia':
            out[name] = np.array(data.M)
        elif name == 'coriolis':
            out[name] = np.array(data.C)
        elif name == 'gravity':
            out[name] = np.array(data.G)
        elif name == 'stiffness_forces':
            out[name] = np.array(data.stiffness_forces)
        elif name == 'damping_forces':
            out[name] = _damping_forces(model, qd)
        elif name == 'generalized_forces':
            out[name] = np.array(data.tau)
    if 'inertia_load' in wanted or 'inertia_coupling' in wanted:
        blocks = model.blocks(q)
        if 'inertia_load' in wanted:
            out['inertia_load'] = np.array(blocks['M_LS'])
        if 'inertia_coupling' in wanted:
            out['inertia_coupling'] = np.array(blocks['M_cp'])
    _check_finite(out)
    return DynamicsAnswer(tuple(model.coordinates), out, mapping.defaulted)


def _point_values(points: Sequence[Sequence[float]], count: int, what: str,
                  names: Sequence[str], optional: bool) -> np.ndarray:
    out = np.zeros((len(points), count))
    for k, values in enumerate(points):
        arr = as_values(values, count, f'trajectory.points[{k}].{what}', names, optional)
        if arr is not None:
            out[k] = arr
    return out


def inverse_dynamics(model, names: Sequence[str], positions: Sequence[Sequence[float]],
                     velocities: Sequence[Sequence[float]],
                     accelerations: Sequence[Sequence[float]], *, max_effort: float = 0.0,
                     max_points: int = DEFAULT_MAX_POINTS,
                     solver: Optional[InverseDynamicsSolver] = None,
                     pause: Optional[Callable[[], None]] = None) -> TrajectoryAnswer:
    r"""
    Return the efforts and modal accelerations along a trajectory, point by point.

    ``positions``, ``velocities``, ``accelerations`` hold one sequence per point in ``names``
    order (velocities and accelerations may be empty for zero).  At each point the actuated
    coordinates follow the point's accelerations exactly: ``solver.solve(M, h, a_r)`` (the
    node's law with no feedback; ``solver`` defaults to one for ``model``'s ``B``), with
    modal coordinates not named at 0.  ``efforts`` are in ``names`` order (0 for a modal
    name).  ``first_violation`` is the first point with ``|tau| > max_effort`` (-1 if none,
    or if ``max_effort`` is 0).  Raise :class:`QueryError` for a bad request (as
    :func:`compute_dynamics`, plus no points or more than ``max_points``, and a
    near-singular point).  ``pause`` is called after every point (a server passes
    ``time.sleep(0)``: it hands the GIL to its other threads between points).
    """
    names = [str(n) for n in names]
    points = len(positions)
    if points == 0:
        raise QueryError('trajectory: no points')
    if points > max_points:
        raise QueryError(f'trajectory: {points} points, more than max_trajectory_points '
                         f'({max_points})')
    if len(velocities) != points or len(accelerations) != points:
        raise QueryError('trajectory: velocities and accelerations need one entry per point')
    mapping = map_names(model.coordinates, model.actuated, names, 'trajectory.joint_names')
    count = len(names)
    pos = _point_values(positions, count, 'positions', names, optional=False)
    vel = _point_values(velocities, count, 'velocities', names, optional=True)
    acc = _point_values(accelerations, count, 'accelerations', names, optional=True)
    n = model.size
    Q = np.zeros((points, n))
    QD = np.zeros((points, n))
    QDD = np.zeros((points, n))
    Q[:, mapping.index] = pos
    QD[:, mapping.index] = vel
    QDD[:, mapping.index] = acc
    r = actuated_indices(model.coordinates, model.actuated)
    if solver is None:
        solver = InverseDynamicsSolver(n, r, model.input_matrix())
    batch = model.evaluate_batch(Q, QD)
    actuated_pos = {name: i for i, name in enumerate(model.actuated)}
    effort_of = [actuated_pos.get(name) for name in names]
    efforts = np.zeros((points, count))
    modal = solver.f
    modal_acc = np.zeros((points, modal.size))
    first = -1
    for k in range(points):
        M, h = batch.M[k], batch.tau[k]
        if not (np.all(np.isfinite(M)) and np.all(np.isfinite(h))):
            raise QueryError(f'trajectory.points[{k}]: the terms are not finite there '
                             '(values too large for the model)')
        try:
            result = solver.solve(M, h, QDD[k, r])
        except SingularityError as error:
            raise QueryError(f'trajectory.points[{k}]: {error}') from None
        tau = result.tau
        if not np.all(np.isfinite(tau)):
            raise QueryError(f'trajectory.points[{k}]: the efforts are not finite')
        for i, j in enumerate(effort_of):
            if j is not None:
                efforts[k, i] = tau[j]
        modal_acc[k] = result.qdd[modal]
        if first < 0 and max_effort > 0.0 and np.any(np.abs(tau) > max_effort):
            first = k
        if pause is not None:
            pause()
    modal_names = tuple(model.coordinates[i] for i in modal)
    return TrajectoryAnswer(efforts, modal_names, modal_acc, float(max_effort), first,
                            mapping.defaulted)


def describe_defaulted(defaulted: Sequence[str]) -> str:
    """Return the note on coordinates taken as 0 ('' when none)."""
    if not defaulted:
        return ''
    return f'not given, taken as 0: {", ".join(defaulted)}'
