"""ROS 2 nodes and the closed-loop demo built on serialdyn_ros.core."""
