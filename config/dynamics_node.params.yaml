# Example parameters of dynamics_node (serialdyn_ros).
#
#   dynamics_node --ros-args --params-file config/dynamics_node.params.yaml
#   ros2 launch serialdyn_ros dynamics.launch.py params_file:=<this file>
#
# Read-only parameters (a change means re-deriving; ~/reload re-reads the files):
#   system_file, large_arm, small_arm, large_arm_root_link, large_arm_tip_link,
#   small_arm_root_link, small_arm_tip_link, small_arm_from_topic, cache_dir,
#   command_joints, qos_depth, executor, diagnostics_period.
# Changeable at run time without re-deriving: values.*, gravity, kp, kd, max_effort,
#   state_timeout, prediction_time, max_condition, publish_terms, export_simplify,
#   export_terms.
dynamics_node:
  ros__parameters:
    # The system description: an absolute path or package://<package>/<path>.
    system_file: package://serialdyn_ros/config/mobile_manipulator.yaml

    # Inline sections replacing those of system_file (leave empty to keep the file's).
    # They may use only the parameters declared in system_file.  Here: the arm is mounted
    # 5 cm further forward and the forearm's centre of mass is 2 cm further out.
    large_arm: |
      name: vehicle
      joints:
        - {name: base_x, type: prismatic, axis: [1, 0, 0], link: {name: base_x_link}}
        - {name: base_y, type: prismatic, axis: [0, 1, 0], link: {name: base_y_link}}
        - name: base_yaw
          type: revolute
          axis: [0, 0, 1]
          link:
            name: chassis
            mass: m3
            com: [0, 0, 0]
            inertia: {ixx: I3x, iyy: I3y, izz: I3z}
      tip: {xyz: [L3 + 0.05, 0, 0], rpy: [0, 0, 0]}
    small_arm: |
      name: arm
      joints:
        - {name: shoulder_yaw, type: revolute, axis: [0, 0, 1], link: {name: turret}}
        - name: shoulder_pitch
          type: revolute
          axis: [0, 0, 1]
          origin: {xyz: [0, 0, 0], rpy: [pi/2, 0, 0]}
          link:
            name: upper_arm
            mass: m5
            com: [L5c, 0, 0]
            inertia: {ixx: I5x, iyy: I5y, izz: I5z}
        - name: elbow
          type: revolute
          axis: [0, 0, 1]
          origin: {xyz: [L5, 0, 0], rpy: [0, 0, 0]}
          link:
            name: forearm
            mass: m6
            com: [L6c + 0.02, 0, 0]
            inertia: {ixx: I6x, iyy: I6y, izz: I6z}

    # An arm may also be given as URDF XML (text starting with "<") in large_arm/small_arm;
    # the chain runs from <arm>_root_link to <arm>_tip_link ("" = from system_file's
    # section if it is URDF-based, else the URDF's root link and the end of an unbranched
    # chain).  Or the small arm comes from the URDF on a topic (transient local), as
    # robot_state_publisher publishes it (then leave small_arm empty):
    # small_arm_root_link: base_link
    # small_arm_tip_link: tool0
    # small_arm_from_topic: /robot_description

    # Parameter values (defaults from the description; write numbers, e.g. 3.0).
    values:
      m6: 3.0            # forearm with a 0.5 kg payload

    # gravity: [0.0, 0.0, -9.81]   # override of the description's gravity ([] = keep)

    # Computed-torque gains, one per actuated joint in model order (base_x, base_y,
    # base_yaw, shoulder_yaw, shoulder_pitch, elbow) or one value for all.
    kp: [100.0]
    kd: [20.0]

    # Order of ~/commands (what effort_controllers/JointGroupEffortController expects);
    # [] = the actuated joints in model order.
    command_joints: [base_x, base_y, base_yaw, shoulder_yaw, shoulder_pitch, elbow]

    max_effort: 0.0        # clamp each command to +-max_effort (0 = unlimited)
    state_timeout: 0.5     # s without joint_states: one zero command, then silence
    prediction_time: 0.0   # s ahead for the law (half the command period in a sampled loop)
    max_condition: 1.0e8   # refuse to command when cond(M) exceeds this
    publish_terms: true    # publish M, C, G, K q and the coupling blocks
    qos_depth: 100         # joint_states queued while a callback runs (0.1 s at 1 kHz)
    executor: events       # rclpy's EventsExecutor (least time per message); or single_threaded
    # cache_dir: ""        # "" = no cache; default ~/.cache/serialdyn_ros
