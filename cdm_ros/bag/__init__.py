"""rosbag2 recording and reading with the `rosbags` library (ROS 2 Jazzy message types).

`writer` and `reader` do not need ROS; `recorder` is the rclpy node that records the
pipeline's topics with raw (still serialised) subscriptions. Importing `cdm_ros.nodes`
here (stdlib only) gives the recorder's process, when it is one, the nodes' quiet stop on
a SIGINT during its imports (see that package's docstring).
"""

import cdm_ros.nodes  # noqa: F401
