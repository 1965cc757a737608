"""
Launch the closed-loop demo graph: ``dynamics_node`` + ``sim_node`` + ``reference_node``.

    ros2 launch serialdyn_ros demo.launch.py
    ros2 launch serialdyn_ros demo.launch.py config:=macro_micro kp:=400.0 kd:=40.0

The same graph as the ``demo`` executable, without its monitor (run ``demo`` for the live
tracking error and the summary).  The simulator runs in lockstep with the dynamics node
(paired by the stamp of ``/dynamics_node/computed_torque``) and publishes its simulated
time on ``/clock``, which the reference node follows; the dynamics node evaluates the law
half a period ahead (``prediction_time``).  Suggested gains: kp 100, kd 20 for
mobile_manipulator; kp 400, kd 40 for macro_micro.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Return the launch description of the three nodes."""
    system_file = ParameterValue(
        ['package://serialdyn_ros/config/', LaunchConfiguration('config'), '.yaml'],
        value_type=str)
    rate = LaunchConfiguration('rate')
    return LaunchDescription([
        DeclareLaunchArgument('config', default_value='mobile_manipulator',
                              description='mobile_manipulator or macro_micro'),
        DeclareLaunchArgument('kp', default_value='100.0', description='proportional gain'),
        DeclareLaunchArgument('kd', default_value='20.0', description='derivative gain'),
        DeclareLaunchArgument('rate', default_value='1000.0',
                              description='simulator rate (Hz)'),
        DeclareLaunchArgument('prediction_time', default_value='0.0005',
                              description='dynamics_node prediction_time: half a period'),
        Node(
            package='serialdyn_ros', executable='dynamics_node', name='dynamics_node',
            output='screen',
            parameters=[{
                'system_file': system_file,
                'kp': ParameterValue(['[', LaunchConfiguration('kp'), ']'], value_type=None),
                'kd': ParameterValue(['[', LaunchConfiguration('kd'), ']'], value_type=None),
                'prediction_time': ParameterValue(LaunchConfiguration('prediction_time'),
                                                  value_type=float),
            }],
        ),
        Node(
            package='serialdyn_ros', executable='sim_node', name='sim_node', output='screen',
            parameters=[{
                'system_file': system_file,
                'rate': ParameterValue(rate, value_type=float),
                'lockstep': True,
                'publish_clock': True,
            }],
            remappings=[('~/commands', '/dynamics_node/commands'),
                        ('~/efforts', '/dynamics_node/computed_torque')],
        ),
        Node(
            package='serialdyn_ros', executable='reference_node', name='reference_node',
            output='screen',
            parameters=[{'system_file': system_file, 'use_sim_time': True}],
            remappings=[('~/reference', '/dynamics_node/reference')],
        ),
    ])
