"""ROS 2 node entry points of cdm_ros (console scripts declared in setup.py)."""
