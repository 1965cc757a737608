"""Check the shipped ros2_control controller file against the model it is paired with."""

from pathlib import Path

import yaml

from serialdyn_ros.core.description import load_system

ROOT = Path(__file__).resolve().parents[1]


def test_effort_controller_joints_are_the_default_command_joints():
    """The controller's joints equal the actuated joints of mobile_manipulator, in order."""
    controllers = yaml.safe_load(
        (ROOT / 'config' / 'ros2_control' / 'effort_controllers.yaml').read_text())
    manager = controllers['controller_manager']['ros__parameters']
    assert manager['effort_controller']['type'] == (
        'effort_controllers/JointGroupEffortController')
    assert manager['joint_state_broadcaster']['type'] == (
        'joint_state_broadcaster/JointStateBroadcaster')
    system = load_system(str(ROOT / 'config' / 'mobile_manipulator.yaml'))
    actuated = list(system.large_arm.joint_names + system.small_arm.joint_names)
    assert controllers['effort_controller']['ros__parameters']['joints'] == actuated
