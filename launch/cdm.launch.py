"""Launch the CDM pipeline: sim driver -> DOB -> CDM inference -> QP checker.

    ros2 launch cdm_ros cdm.launch.py [seed:=0] [refine:=true] [use_sim:=true]

With ``use_sim:=false`` the simulated driver is not started, so a real Gen3 driver can
publish /joint_states and /base_ft instead (see msg_conventions.md).
"""

# ruff: noqa: I001  (`launch` is ROS's package, not this repo's launch/ folder)
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'cdm_ros'


def generate_launch_description() -> LaunchDescription:
    seed = LaunchConfiguration('seed')
    refine = LaunchConfiguration('refine')
    use_sim = LaunchConfiguration('use_sim')

    return LaunchDescription([
        DeclareLaunchArgument(
            'seed', default_value='0',
            description='Seed of the simulated contact scenarios (sim_driver_node).'),
        DeclareLaunchArgument(
            'refine', default_value='true',
            description='Physics refinement of the CDM samples in cdm_node.'),
        DeclareLaunchArgument(
            'use_sim', default_value='true',
            description='Start the MuJoCo sim driver; false when a real driver publishes '
                        '/joint_states and /base_ft.'),
        Node(
            package=PACKAGE,
            executable='sim_driver_node',
            name='sim_driver',
            output='screen',
            parameters=[{'seed': ParameterValue(seed, value_type=int)}],
            condition=IfCondition(use_sim),
        ),
        Node(
            package=PACKAGE,
            executable='dob_node',
            name='dob',
            output='screen',
        ),
        Node(
            package=PACKAGE,
            executable='cdm_node',
            name='cdm',
            output='screen',
            parameters=[{'refine': ParameterValue(refine, value_type=bool)}],
        ),
        Node(
            package=PACKAGE,
            executable='qp_checker_node',
            name='qp_checker',
            output='screen',
        ),
    ])
