r"""
Vibration options of the demo: ``--damping``, ``--impulse`` and the divergence check.

``--damping`` turns on the damping that suits the control law in use:

* exact law (the lockstep loop): the dynamics node's ``vibration_damping``
  (:mod:`serialdyn_ros.core.vibration`) with :data:`DAMPING_DEFAULTS`: a gain of 2/s on
  every modal coordinate (for ``config/macro_micro.yaml`` an added damping ratio of about
  0.1 on the first macro mode, 4.9 rad/s with the joints held; the second mode, which SAM's
  reaction hardly reaches, keeps its structural damping), a reference shift that leaks back
  at 0.5/s, bounded to 0.5 rad, and a correction bounded to 50 rad/s^2;
* collocated law (the free-running loop): ``swing_damping`` with :data:`SWING_DEFAULTS`
  (:mod:`serialdyn_ros.core.collocated`): with the modes free at the joints, what rings
  after a disturbance is the large arm's slow swing on its servo (about 1.3 rad/s), which
  the small arm has no authority over at that frequency; 2/s below 10 rad/s damps it
  to about critical.

``--impulse T,FX,FY,FZ`` sends one ``geometry_msgs/WrenchStamped`` to
``/sim_node/disturbance``: a force (N, the large arm's tip frame) acting for
:data:`IMPULSE_DURATION` from ``T`` seconds after the start of tracking (stamped in the
simulator's time base, sent at once so that the simulator has it ahead of time).  Without
a trajectory option (``--amplitude``) the reference then holds the initial pose, and the
simulator starts at the static equilibrium of that pose, so what rings after the pulse is
the pulse's response.

Divergence: the demo exits with :data:`DIVERGED_EXIT` when a one-second window's RMS
tracking error of any joint exceeds ``--diverged`` (rad or m, default
:data:`DEFAULT_DIVERGED`), instead of reporting a summary of a run that fell apart.
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

#: ``vibration_damping`` settings of ``--damping`` (gain per mode in 1/s, or one for all).
DAMPING_DEFAULTS = {'vibration_damping': [2.0], 'vibration_recenter_rate': 0.5,
                    'vibration_max_offset': 0.5, 'vibration_max_acceleration': 50.0}
#: ``swing_damping`` settings of ``--damping`` with the collocated law (1/s, rad/s).
SWING_DEFAULTS = {'swing_damping': 2.0, 'swing_cutoff': 10.0}
#: Duration of the ``--impulse`` pulse (s).
IMPULSE_DURATION = 0.01
#: Default ``--diverged`` bound on a window's RMS joint error (rad or m).
DEFAULT_DIVERGED = 0.5
#: Exit code of a run whose tracking diverged.
DIVERGED_EXIT = 3
DISTURBANCE_TOPIC = '/sim_node/disturbance'


def parse_impulse(text: str) -> Tuple[float, float, float, float]:
    """Return ``(T, FX, FY, FZ)`` of ``--impulse T,FX,FY,FZ``; ValueError if malformed."""
    parts = text.split(',')
    if len(parts) != 4:
        raise ValueError(f'expected T,FX,FY,FZ (4 numbers), got {text!r}')
    values = tuple(float(p) for p in parts)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f'values must be finite, got {text!r}')
    if not values[0] >= 1.0:
        raise ValueError(f'T must be >= 1 s after the start of tracking (the simulator '
                         f'derives the tip Jacobians when the pulse arrives), got {values[0]}')
    return values


def damping_arguments(gains: Optional[Sequence[float]] = None,
                      law: str = 'exact') -> List[str]:
    """Return the dynamics node's ``-p`` arguments that turn on the damping of ``law``."""
    settings = dict(SWING_DEFAULTS if law == 'collocated' else DAMPING_DEFAULTS)
    if gains is not None:
        settings['vibration_damping'] = list(gains)
    out: List[str] = []
    for name, value in settings.items():
        text = ('[' + ', '.join(f'{float(v)}' for v in value) + ']'
                if isinstance(value, list) else f'{float(value)}')
        out += ['-p', f'{name}:={text}']
    return out


class ImpulseSender:
    """Send the ``--impulse`` wrench once tracking has started."""

    def __init__(self, node: Node, impulse: Tuple[float, float, float, float]) -> None:
        """Create the publisher on :data:`DISTURBANCE_TOPIC`."""
        qos = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._pub = node.create_publisher(WrenchStamped, DISTURBANCE_TOPIC, qos)
        self.impulse = impulse
        self.sent_at: Optional[float] = None

    def ready(self) -> bool:
        """Return whether the simulator subscribes (the message would not be lost)."""
        return self._pub.get_subscription_count() > 0

    def send(self, origin: float) -> float:
        """Send the pulse for ``origin + T`` (``origin`` = the first tracked stamp)."""
        start = origin + self.impulse[0]
        msg = WrenchStamped()
        msg.header.stamp.sec, nanos = divmod(int(round(start * 1e9)), 1_000_000_000)
        msg.header.stamp.nanosec = nanos
        msg.header.frame_id = 'large_arm_tip'
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = self.impulse[1:]
        self._pub.publish(msg)
        self.sent_at = start
        return start


def diverged(rms: np.ndarray, bound: float, joints: Sequence[str]) -> str:
    """Return why a window's RMS error per joint shows divergence, or ''."""
    worst = int(np.argmax(rms)) if len(rms) else 0
    if len(rms) and not (rms[worst] <= bound):
        return (f'tracking diverged: RMS error of {joints[worst]} over the last second '
                f'{rms[worst]:.4g} > --diverged {bound:g}')
    return ''
