"""
Check sim_node's physical bound and the demo's vibration options on the installed package.

A plant started with RALF's first link deflected 2.4 m at the tip (modal coordinate 1.2,
tip value 2, link 3 m, bound 0.5 x length) must stop at once with exit code 1 and a fatal
line naming the link; the demo must refuse a malformed ``--impulse`` with one line.
"""

import subprocess

import pytest

import ros_helpers


@pytest.mark.integration
def test_sim_node_stops_beyond_its_physical_bound(installed_prefix, tmp_path):
    initial = '[0.0, 0.0, 1.2, 0.0, 0.0, 0.0]'
    sim = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'sim_node'),
        ['--ros-args', '-p', f'system_file:={ros_helpers.CONFIG / "macro_micro.yaml"}',
         '-p', f'initial_positions:={initial}', '-p', 'start_at_rest:=false',
         '-p', 'hold_until_command:=false'],
        ros_helpers.node_env(installed_prefix), tmp_path / 'logs')
    try:
        code = sim.popen.wait(120.0)
    except subprocess.TimeoutExpired:
        sim.stop()
        raise AssertionError('sim_node kept running beyond its bound:\n' + sim.output())
    output = sim.output()
    assert code == 1, output
    assert 'left its physical bound' in output and 'ralf_link1' in output, output


@pytest.mark.parametrize('value', ['2,0,200', '0.5,0,200,0', 'a,b,c,d'])
def test_demo_refuses_a_malformed_impulse(installed_prefix, value, tmp_path):
    demo = subprocess.run(
        [str(ros_helpers.executable(installed_prefix, 'demo')), '--impulse', value],
        capture_output=True, text=True, timeout=60,
        env=ros_helpers.node_env(installed_prefix))
    assert demo.returncode == 2, demo.stderr
    assert '--impulse' in demo.stderr and len(demo.stderr.strip().splitlines()) == 1
