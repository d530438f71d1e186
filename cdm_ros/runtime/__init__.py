"""ROS-free helpers of the nodes: validation, stamp pairing, windows, detection, codecs.

Nothing here imports rclpy or a ROS message package: the nodes (cdm_ros/nodes) parse a
message into numpy with these functions, call the core, and build the reply. Readers
are duck-typed on message attributes, so the same functions decode an rclpy message and
a message deserialised from a rosbag by `rosbags`.
"""
