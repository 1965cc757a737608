"""
Soak the installed ``dynamics_node`` for 30 s at 500 Hz (the suite's short version).

:func:`bench.soak_node.soak` publishes ``joint_states`` (a smooth trajectory), reads the
node's ``/proc/<pid>`` figures after a 5 s warm-up and at the end, calls ``~/describe`` every
5 s and counts the efforts that come back (``~/computed_torque``, stamped, one per
``~/commands`` message) and the states the node processed (``~/describe``).  Asserted: no
resident-memory growth above 5 MB, no file-descriptor or thread growth, ``~/describe``
answers every time within 2 s, at least 90 % of the states processed and answered, and the
node alive (then a clean exit on SIGINT).  The publisher must sustain at least 500 Hz on
this machine, else the test is skipped (a limit of the machine, not of the node).

The rate is 500 Hz (``SERIALDYN_SOAK_RATE`` overrides it): at 1 kHz on a loaded 2-core
machine up to 10 % of the best-effort ``joint_states`` are lost before they reach the node,
and this test asserts only what is robust.  ``python bench/soak_node.py`` is the 5 minute
run at 1 kHz.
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
    """Memory, fds and threads stay flat; describe answers; >= 90 % of states answered."""
    figures = soak(str(ros_helpers.executable(installed_prefix, 'dynamics_node')),
                   ros_helpers.node_env(installed_prefix, tmp_path / 'xdg'), tmp_path,
                   duration=DURATION, rate=RATE)
    print(table(figures))
    print('soak figures:', json.dumps(figures))
    if figures['achieved_rate_hz'] < 500.0:
        pytest.skip(f'this machine published only {figures["achieved_rate_hz"]} Hz')
    assert figures['alive'] and figures['exit_code'] == 0, figures
    assert figures['rss_growth_mb'] < 5.0, figures
    assert figures['fds_end'] <= figures['fds_warm'], figures
    assert figures['threads_end'] <= figures['threads_warm'], figures
    assert figures['describe_calls'] >= 4 and figures['describe_failures'] == 0, figures
    assert figures['describe_max_s'] < 2.0, figures
    assert figures['node_invalid'] == 0, figures
    assert figures['node_fraction'] >= 0.9, figures
    assert figures['received_fraction'] >= 0.9, figures
    assert figures['received_after_warmup_fraction'] >= 0.9, figures
