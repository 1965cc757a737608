"""
The demo's payload options: which parameters ``--payload-error`` changes, and the closed
loop ``demo --payload-error 0.5 --estimate`` (plant 50 % heavier than the model, the
estimator applied half-way) against the plant's own values.
"""

import json

import pytest

import ros_helpers
from serialdyn_ros.ros.demo_payload import payload_of, sim_arguments
import systems


def test_the_payload_is_the_last_massive_link_of_the_small_arm():
    payload = payload_of(systems.build('case51'), 0.5)
    assert (payload.link, payload.mass, payload.com) == ('forearm', 'm6', ('L6c',))
    assert payload.model == {'m6': 2.5, 'L6c': 0.2}
    assert payload.plant == {'m6': 3.75, 'L6c': 0.2}
    assert payload.targets == pytest.approx({'m6': 3.75, 'm6*L6c': 0.75})
    macro_micro = payload_of(systems.build('case52'), -0.2)
    assert (macro_micro.mass, macro_micro.com) == ('m4', ('l4c',))
    assert macro_micro.plant['m4'] == pytest.approx(0.8 * macro_micro.model['m4'])


def test_a_payload_mass_that_is_not_a_parameter_is_refused_naming_the_field():
    doc = systems.document('mobile_manipulator')
    doc['small_arm']['joints'][2]['link']['mass'] = 2.5
    from serialdyn_ros.core.description import system_from_document
    with pytest.raises(ValueError, match=r'small_arm\.joints\[2\]\.link\.mass'):
        payload_of(system_from_document(doc), 0.5)


def test_the_plant_gets_the_heavier_mass_and_the_noise():
    class Args:
        noise = 1e-4
    payload = payload_of(systems.build('case51'), 0.5)
    assert sim_arguments(Args, payload) == ['-p', 'values.m6:=3.75', '-p', 'noise:=0.0001',
                                            '-p', 'noise_seed:=0']


@pytest.mark.integration
def test_demo_with_a_heavier_plant_estimates_and_applies_the_payload(installed_prefix,
                                                                     tmp_path):
    """
    ``demo --payload-error 0.5 --estimate 0.5``: the plant's m6 is 1.5 x 2.5 = 3.75 (L6c
    0.2); the estimate and what dynamics_node takes are within 1 % of it, and the tracking
    error once it is applied is a small fraction of the error with the wrong model.
    """
    summary_file = tmp_path / 'summary.json'
    demo = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'demo'),
        ['--payload-error', '0.5', '--estimate', '0.5', '--duration', '3.5',
         '--wall-limit', '900', '--json', str(summary_file)],
        ros_helpers.node_env(installed_prefix), tmp_path / 'logs')
    code = demo.wait(1200.0)
    output = demo.output()
    assert code == 0, output
    payload = json.loads(summary_file.read_text())['payload']
    plant = {'m6': 1.5 * 2.5, 'm6*L6c': 1.5 * 2.5 * 0.2}
    assert payload['model']['m6'] == 2.5 and payload['plant']['m6'] == plant['m6']
    for name, value in plant.items():
        assert abs(payload['final'][name] / value - 1.0) < 0.01, output
    assert payload['convergence']['since_first_update'] is not None, output
    applied = payload['applied']
    assert applied and abs(applied[-1]['m6'] / plant['m6'] - 1.0) < 0.01, output
    before, after = payload['rms']['before'], payload['rms']['after']
    assert after['elbow'] < 0.01 * before['elbow'], output
    assert 'RMS before applying' in output and 'final estimate' in output
