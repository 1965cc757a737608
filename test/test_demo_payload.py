"""
The demo's payload options: which parameters ``--payload-error`` changes, and the closed
loop ``demo --payload-error 0.5 --estimate`` (plant 50 % heavier than the model, the
estimator applied half-way) against the plant's own values.
"""

import pytest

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
