r"""
Serve the coupled system's natural modes at the node's current state: ``~/modes``.

A thin adapter over :func:`serialdyn_ros.core.natural_modes.natural_modes`: a
``std_srvs/Trigger`` whose answer is one JSON object,

.. code-block:: text

    {"system": ..., "coordinates": [...], "q": [...current state...],
     "held": {...all joints clamped...}, "free": {...all joints free...}}

each of ``held`` and ``free`` as ``serialdyn modes --format json`` prints it (``q`` there is
the rest state linearised about: the current joint values, the modal coordinates relaxed
to their static equilibrium).  Without a model or before every joint has been received the
answer is ``success: false`` with the reason; an unexpected error too (the service never
raises into the executor).
"""

from __future__ import annotations

from dataclasses import dataclass
import json
from typing import Any, Callable, Optional, Sequence

import numpy as np
from std_srvs.srv import Trigger

from serialdyn_ros.core.natural_modes import natural_modes

MODES_SERVICE = '~/modes'


@dataclass(frozen=True)
class ModesContext:
    """What ``~/modes`` answers from: the current model, state and system name."""

    model: Any
    q: np.ndarray
    ready: bool
    system: str = ''


def modes_document(model: Any, q: Sequence[float], system: str = '') -> dict:
    """Return the ``~/modes`` JSON document of ``model`` at ``q``."""
    joints = list(model.actuated)
    return {'system': system, 'coordinates': list(model.coordinates),
            'q': [float(v) for v in q],
            'held': natural_modes(model, q, joints).to_json(),
            'free': natural_modes(model, q, ()).to_json()}


class ModesService:
    """Register ``~/modes`` with a service factory (e.g. the node's query thread)."""

    def __init__(self, create_service: Callable[..., Any],
                 context: Callable[[], Optional[ModesContext]], logger: Any) -> None:
        """Create the service; ``context()`` is called once per request."""
        self._context = context
        self._logger = logger
        self.service = create_service(Trigger, MODES_SERVICE, self.modes_callback)

    def modes_callback(self, request: Trigger.Request,
                       response: Trigger.Response) -> Trigger.Response:
        """Answer ~/modes with the natural modes at the current state (JSON)."""
        try:
            context = self._context()
            if context is None:
                response.success, response.message = False, 'no model yet'
            elif not context.ready:
                response.success = False
                response.message = 'no full joint state yet (every actuated joint is needed)'
            else:
                document = modes_document(context.model, np.array(context.q, dtype=float),
                                          context.system)
                response.message = json.dumps(document, allow_nan=False)
                response.success = True
        except Exception as error:  # noqa: B902 - answer, never raise into the executor
            self._logger.error(f'~/modes: {type(error).__name__}: {error}',
                               throttle_duration_sec=5.0)
            response.success = False
            response.message = f'modes failed: {type(error).__name__}: {error}'
        return response
