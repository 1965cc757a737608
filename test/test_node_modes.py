"""
Integration test of ``dynamics_node``'s ``~/modes`` (std_srvs/Trigger, JSON): real DDS.

The node runs the macro/micro system; after a full joint state it answers with the natural
modes at that state, all joints held and all free.  The test compares them with
:func:`serialdyn_ros.core.natural_modes.natural_modes` of a model built in this process at
the same state (and, for the held case, with ``eig(K + dG/dq, M)`` of the modal block).
"""

import json
import signal

from builtin_interfaces.msg import Time
import numpy as np
from numpy.testing import assert_allclose
import pytest
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
import yaml

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.natural_modes import gravity_stiffness, natural_modes
from serialdyn_ros.core.pipeline import build_model

pytestmark = pytest.mark.integration

NODE = '/modes_node'
Q = [0.2, 0.6, 0.0, 0.0, -0.4, 0.9]


@pytest.fixture(scope='module')
def node(installed_prefix, tmp_path_factory, model_cache):
    """Start dynamics_node on macro_micro (model cache warmed here)."""
    root = tmp_path_factory.mktemp('modes_node')
    cache = root / 'cache' / 'serialdyn_ros'
    system = system_from_document(ros_helpers.document('macro_micro'))
    model_cache(cache, 'macro_micro')
    params = root / 'params.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'system_file': str(ros_helpers.CONFIG / 'macro_micro.yaml'),
        'cache_dir': str(cache), 'state_timeout': 0.0}}}))
    env = ros_helpers.node_env(installed_prefix, root / 'cache')
    process = Process(ros_helpers.executable(installed_prefix, 'dynamics_node'),
                      ['--ros-args', '--params-file', str(params),
                       '-r', '__node:=modes_node'], env, root / 'logs')
    ros = RosClient('serialdyn_modes_client')
    try:
        ros_helpers.wait_for_service(ros, process, NODE + '/modes')
        yield ros, process, system
    finally:
        ros.close()
        if process.alive():
            process.stop(signal.SIGINT)


def test_modes_service_answers_at_the_current_state(node):
    """~/modes: refused before a joint state, then the core's natural modes at that state."""
    ros, process, system = node
    before = ros.call(Trigger, NODE + '/modes')
    assert not before.success and 'joint state' in before.message
    coordinates = list(system.coordinate_names)
    publisher = ros.publisher(JointState, 'joint_states')
    msg = JointState(name=coordinates, position=Q, velocity=[0.0] * len(Q))
    msg.header.stamp = Time(sec=1)

    def answered():
        publisher.publish(msg)
        response = ros.call(Trigger, NODE + '/modes')
        return response if response.success else None

    ros_helpers.wait_until(lambda: answered() is not None, 30.0,
                           f'~/modes to answer (log {process.log})')
    document = json.loads(answered().message)
    assert document['system'] == 'macro_micro'
    assert document['coordinates'] == coordinates
    assert_allclose(document['q'], Q, atol=0)
    model = build_model(system, backend='lambda').model
    joints = list(model.actuated)
    for key, hold in (('held', joints), ('free', [])):
        expected = natural_modes(model, Q, hold)
        got = document[key]
        assert got['held'] == list(expected.held)
        assert_allclose([m['frequency_hz'] for m in got['modes']], expected.frequency_hz,
                        rtol=1e-7)
        assert_allclose(got['q'], expected.q, rtol=1e-9, atol=1e-12)
    # Held: the modal block of eig(K + dG/dq, M) at the relaxed state, computed here.
    q = np.array(document['held']['q'])
    modal = [k for k, c in enumerate(coordinates) if c not in joints]
    idx = np.ix_(modal, modal)
    A = (model.stiffness_matrix() + gravity_stiffness(model, q))[idx]
    omega2 = np.sort(np.linalg.eigvals(np.linalg.solve(model.mass_matrix(q)[idx], A)).real)
    assert_allclose([m['frequency_hz'] for m in document['held']['modes']],
                    np.sqrt(omega2) / (2 * np.pi), rtol=1e-7)
