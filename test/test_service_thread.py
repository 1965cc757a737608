"""
Tests of :class:`serialdyn_ros.ros.service_thread.CallbackGroupThread`.

A node spun by either executor the dynamics node offers (EventsExecutor, rclpy's
SingleThreadedExecutor) keeps running its 1 kHz timer while a service of the *same node*,
served by the group's thread, sleeps; the service and a subscription are the node's own
(graph introspection lists them under it, no helper node exists), and stopping the group
destroys them.
"""

import threading
import time

import pytest
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ros_helpers import RosClient, wait_until
from serialdyn_ros.ros.common import EXECUTORS, make_executor
from serialdyn_ros.ros.service_thread import CallbackGroupThread

SLEEP = 1.5


@pytest.fixture(scope='module')
def client():
    """Return an rclpy client with its own context and executor thread."""
    ros = RosClient('service_thread_client')
    yield ros
    ros.close()


@pytest.mark.parametrize('kind', EXECUTORS)
def test_a_slow_service_runs_beside_the_loop(client, kind):
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    name = f'service_thread_{kind}'
    node = Node(name, context=context)
    ticks = [0]
    node.create_timer(0.001, lambda: ticks.__setitem__(0, ticks[0] + 1))
    seen = {}

    def slow(request, response):
        seen['service'] = threading.current_thread().name
        start = ticks[0]
        time.sleep(SLEEP)
        response.success = True
        response.message = str(ticks[0] - start)
        return response

    group = CallbackGroupThread(node, 'test-services')
    group.create_service(Trigger, '~/slow', slow)
    group.create_subscription(String, '~/text',
                              lambda msg: seen.setdefault('topic', (
                                  threading.current_thread().name, msg.data)), 10)
    group.start()
    executor = make_executor(kind, context)
    executor.add_node(node)
    done = threading.Event()

    def spin():
        while context.ok() and not done.is_set():
            executor.spin_once(timeout_sec=0.1)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        response = client.call(Trigger, f'/{name}/slow', timeout=60.0)
        assert response.success
        assert int(response.message) >= 10, 'the timer stalled while the service ran'
        assert seen['service'] == 'test-services'
        publisher = client.publisher(String, f'/{name}/text')
        wait_until(lambda: publisher.get_subscription_count() > 0, 30.0, 'subscription')
        wait_until(lambda: (publisher.publish(String(data='hello')) or 'topic' in seen),
                   30.0, 'message in the group thread', every=0.1)
        assert seen['topic'] == ('test-services', 'hello')
        services = dict(client.node.get_service_names_and_types_by_node(name, '/'))
        assert f'/{name}/slow' in services
        nodes = client.node.get_node_names()
        assert name in nodes and not [n for n in nodes if n.endswith('_worker')], nodes
        group.stop()
        assert not group.thread.is_alive()
        wait_until(lambda: f'/{name}/slow' not in dict(
            client.node.get_service_names_and_types_by_node(name, '/')), 30.0,
            'the service to be gone after stop()')
    finally:
        done.set()
        thread.join(5.0)
        group.stop()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
