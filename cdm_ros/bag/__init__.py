"""rosbag2 files with the `rosbags` library (ROS 2 Jazzy message types), no ROS needed.

`writer` and `reader` write and read bags (`mcap_stream` the MCAP storage's chunks);
`calibrate` estimates a robot's sensor offsets and noise from a recorded bag. The node
that records the live pipeline is `cdm_ros.nodes.recorder_node`; the offline replay of a
bag through the estimator is `cdm_ros.nodes.replay`.
"""
