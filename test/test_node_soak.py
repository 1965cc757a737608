"""
Soak the installed ``dynamics_node`` for 30 s at 500 Hz (the suite's short version).

:func:`bench.soak_node.soak` publishes ``joint_states`` (a smooth trajectory), reads the
node's ``/proc/<pid>`` figures after a 5 s warm-up and at the end, calls ``~/describe`` every
5 s and counts the efforts that come back (``~/computed_torque``, stamped, one per
``~/commands`` message) and the states the node processed (``~/describe``).  Asserted: no
resident-memory growth above 5 MB, no file-descriptor or thread growth, ``~/describe``
answers every call (within the soak's 10 s per call), no state skipped as invalid, every
effort received answers a state that was sent, the node still answers after the warm-up,
and it is alive (then a clean exit on SIGINT).

No rate, latency or delivery fraction is asserted: they depend on the machine's load
(the publisher's achieved rate, the slowest ``~/describe``, the share of states processed
and answered are printed here and reported with their targets by
``python bench/soak_node.py``, the 5 minute run at 1 kHz).  ``SERIALDYN_SOAK_RATE``
overrides the rate.
"""

import json
import os

import pytest

from bench.soak_node import soak, table
import ros_helpers

pytestmark = pytest.mark.integration

DURATION = 30.0
RATE = float(os.environ.get('SERIALDYN_SOAK_RATE', '500'))


def test_soak_30s(installed_prefix, tmp_path):
    """Memory, fds and threads stay flat; describe answers; the node keeps answering."""
    figures = soak(str(ros_helpers.executable(installed_prefix, 'dynamics_node')),
                   ros_helpers.node_env(installed_prefix, tmp_path / 'xdg'), tmp_path,
                   duration=DURATION, rate=RATE)
    print(table(figures))
    print('soak figures:', json.dumps(figures))
    assert figures['alive'] and figures['exit_code'] == 0, figures
    assert figures['rss_growth_mb'] < 5.0, figures
    assert figures['fds_end'] <= figures['fds_warm'], figures
    assert figures['threads_end'] <= figures['threads_warm'], figures
    assert figures['describe_calls'] >= 4 and figures['describe_failures'] == 0, figures
    assert figures['node_invalid'] == 0, figures
    assert 0 < figures['node_updates'] <= figures['sent'], figures
    # every received effort answers a state that was sent (by its stamp)
    assert figures['torque_received'] > 0 and figures['unknown_stamps'] == 0, figures
    assert figures['received_after_warmup_fraction'] > 0.0, figures
