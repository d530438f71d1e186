"""Launch the CDM pipeline: sim driver -> DOB -> CDM inference -> QP checker [-> recorder].

    ros2 launch cdm_ros cdm.launch.py [seed:=0] [refine:=true] [use_sim:=true]
        [real_time_factor:=1.0] [scenarios:=0] [pause_s:=0.2] [model_dir:=]
        [variant:=sdf] [period_s:=0.016] [input_reliability:=reliable] [record:=]

The same nodes and parameters as `cdm demo` (cdm_ros/demo.py). With ``use_sim:=false``
the simulated driver is not started, so a real Gen3 driver can publish /joint_states and
/base_ft instead (see msg_conventions.md; set input_reliability:=best_effort if it
publishes best effort). ``record:=DIR`` also records every topic into the rosbag2 DIR.
"""

# ruff: noqa: I001  (`launch` is ROS's package, not this repo's launch/ folder)
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import FindExecutable, LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'cdm_ros'

ARGUMENTS = (
    ('seed', '0', 'Seed of the simulated scenarios and of the CDM sampler.'),
    ('refine', 'true', 'Physics refinement of the CDM samples in cdm_node (when the '
                       'engine offers it; cdm_node logs when it does not).'),
    ('estimate_onsets', 'true', 'cdm_node: estimate the windows in which a contact began '
                                '(false for models not trained on them).'),
    ('use_sim', 'true', 'Start the MuJoCo sim driver; false when a real driver publishes '
                        '/joint_states and /base_ft.'),
    ('real_time_factor', '1.0', 'Simulator speed (1 = real time).'),
    ('scenarios', '0', 'Scenarios the simulator plays (0: forever).'),
    ('pause_s', '0.2', 'Rest between simulated scenarios (s).'),
    ('model_dir', '', 'Exported model folder (empty: the installed models).'),
    ('variant', 'sdf', 'Denoiser variant: sdf or nosdf.'),
    ('period_s', '0.016', 'cdm_node inference period (s).'),
    ('input_reliability', 'reliable', 'QoS reliability of the nodes\' subscriptions '
                                      '(best_effort for a best-effort driver).'),
    ('record', '', 'Record every topic into this new rosbag2 folder (empty: no recording).'),
)


def generate_launch_description() -> LaunchDescription:
    arg = {name: LaunchConfiguration(name) for name, _, _ in ARGUMENTS}
    reliability = {'input_reliability': arg['input_reliability']}
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, default, text in ARGUMENTS),
        Node(
            package=PACKAGE,
            executable='sim_driver_node',
            name='sim_driver',
            output='screen',
            parameters=[{
                'seed': ParameterValue(arg['seed'], value_type=int),
                'real_time_factor': ParameterValue(arg['real_time_factor'], value_type=float),
                'scenarios': ParameterValue(arg['scenarios'], value_type=int),
                'pause_s': ParameterValue(arg['pause_s'], value_type=float),
            }],
            condition=IfCondition(arg['use_sim']),
        ),
        Node(
            package=PACKAGE,
            executable='dob_node',
            name='dob',
            output='screen',
            parameters=[reliability],
        ),
        Node(
            package=PACKAGE,
            executable='cdm_node',
            name='cdm',
            output='screen',
            parameters=[{
                **reliability,
                'seed': ParameterValue(arg['seed'], value_type=int),
                'refine': ParameterValue(arg['refine'], value_type=bool),
                'estimate_onsets': ParameterValue(arg['estimate_onsets'], value_type=bool),
                'model_dir': ParameterValue(arg['model_dir'], value_type=str),
                'variant': ParameterValue(arg['variant'], value_type=str),
                'period_s': ParameterValue(arg['period_s'], value_type=float),
            }],
        ),
        Node(
            package=PACKAGE,
            executable='qp_checker_node',
            name='qp_checker',
            output='screen',
            parameters=[reliability],
        ),
        ExecuteProcess(
            cmd=[FindExecutable(name='python3'), '-m', 'cdm_ros.bag.recorder', '--ros-args',
                 '-p', ['bag:=', arg['record']]],
            name='cdm_recorder',
            output='screen',
            condition=IfCondition(PythonExpression(["'", arg['record'], "' != ''"])),
        ),
    ])
