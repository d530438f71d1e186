"""rosbag2 recording and reading with the `rosbags` library (ROS 2 Jazzy message types).

`writer` and `reader` do not need ROS; `recorder` is the rclpy node that records the
pipeline's topics with raw (still serialised) subscriptions.
"""
