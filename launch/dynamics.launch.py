"""
Launch ``dynamics_node`` with a parameters file.

    ros2 launch serialdyn_ros dynamics.launch.py
    ros2 launch serialdyn_ros dynamics.launch.py params_file:=/path/to/params.yaml \
        commands_topic:=/effort_controller/commands

``commands_topic`` is where the efforts go: the ``commands`` topic of a ros2_control
``effort_controllers/JointGroupEffortController`` (default: the node's own
``/dynamics_node/commands``).  Joint states come from ``/joint_states``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Return the launch description: one dynamics_node."""
    default_params = PathJoinSubstitution(
        [FindPackageShare('serialdyn_ros'), 'config', 'dynamics_node.params.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file', default_value=default_params,
            description='dynamics_node parameters (YAML with dynamics_node: ros__parameters:)'),
        DeclareLaunchArgument(
            'commands_topic', default_value='/dynamics_node/commands',
            description='topic of the efforts, e.g. /effort_controller/commands'),
        DeclareLaunchArgument(
            'joint_states_topic', default_value='/joint_states',
            description='topic of the measured joint (and modal) states'),
        Node(
            package='serialdyn_ros',
            executable='dynamics_node',
            name='dynamics_node',
            output='screen',
            parameters=[LaunchConfiguration('params_file')],
            remappings=[
                ('~/commands', LaunchConfiguration('commands_topic')),
                ('joint_states', LaunchConfiguration('joint_states_topic')),
            ],
        ),
    ])
