# ros2_control controller manager configuration to pair with dynamics_node
# (serialdyn_ros, config/mobile_manipulator.yaml: all six joints actuated).
#
# joint_state_broadcaster publishes /joint_states (what dynamics_node subscribes to);
# effort_controller takes /effort_controller/commands (std_msgs/Float64MultiArray), which
# dynamics_node publishes when started with
#   ros2 launch serialdyn_ros dynamics.launch.py commands_topic:=/effort_controller/commands
# The `joints` list below must equal dynamics_node's `command_joints` (default: the actuated
# joints in model order, see `serialdyn info mobile_manipulator`), in the same order.
controller_manager:
  ros__parameters:
    update_rate: 1000  # Hz
    joint_state_broadcaster:
      type: joint_state_broadcaster/JointStateBroadcaster
    effort_controller:
      type: effort_controllers/JointGroupEffortController

effort_controller:
  ros__parameters:
    joints:
      - base_x
      - base_y
      - base_yaw
      - shoulder_yaw
      - shoulder_pitch
      - elbow
