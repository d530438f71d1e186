"""Launch the CDM pipeline: sim driver -> DOB -> CDM inference -> QP checker [-> recorder].

    ros2 launch cdm_ros cdm.launch.py [params_file:=FILE] [use_sim:=true] [record:=DIR]
        [seed:=] [refine:=] [estimate_onsets:=] [real_time_factor:=] [scenarios:=]
        [pause_s:=] [model_dir:=] [variant:=] [period_s:=] [input_reliability:=]

Every node reads the parameter file (default: the installed config/cdm_ros.yaml, where
every parameter is documented); a launch argument given a value overrides that
parameter in the nodes that have it (left empty, the file's value stands). The same
nodes and parameters as `cdm demo` (cdm_ros/demo.py). With ``use_sim:=false`` the
simulated driver is not started, so a real Gen3 driver can publish /joint_states and
/base_ft instead (see msg_conventions.md; input_reliability:=best_effort if it publishes
best effort). ``record:=DIR`` also records every topic into the rosbag2 DIR.
"""

# ruff: noqa: I001  (`launch` is ROS's package, not this repo's launch/ folder)
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import (
    FindExecutable,
    LaunchConfiguration,
    PathJoinSubstitution,
    PythonExpression,
)
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'cdm_ros'

ARGUMENTS = (
    ('params_file', PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'cdm_ros.yaml']),
     'Parameter file of the nodes (every parameter documented in the installed one).'),
    ('use_sim', 'true', 'Start the MuJoCo sim driver; false when a real driver publishes '
                        '/joint_states and /base_ft.'),
    ('record', '', 'Record every topic into this new rosbag2 folder (empty: no recording).'),
)
"""Launch-level arguments."""

OVERRIDES = (
    # name, nodes that have it, type ('' = YAML rules: numbers and bools; the node checks
    # the type and says what it expects), description
    ('seed', ('sim_driver', 'cdm'), '', 'Seed of the simulated scenarios and of the CDM '
                                        'sampler.'),
    ('refine', ('cdm',), '', 'Physics refinement of the CDM samples in cdm_node.'),
    ('estimate_onsets', ('cdm',), '', 'cdm_node: estimate the windows in which a contact '
                                      'began (false for models not trained on them).'),
    ('real_time_factor', ('sim_driver',), '', 'Simulator speed (1 = real time).'),
    ('scenarios', ('sim_driver',), '', 'Scenarios the simulator plays (0: forever).'),
    ('pause_s', ('sim_driver',), '', 'Rest between simulated scenarios (s).'),
    ('model_dir', ('cdm',), 'str', 'Exported model folder.'),
    ('variant', ('cdm',), 'str', 'Denoiser variant: sdf or nosdf.'),
    ('period_s', ('cdm',), '', 'cdm_node inference period (s).'),
    ('input_reliability', ('dob', 'cdm', 'qp_checker'), 'str',
     "QoS reliability of the nodes' subscriptions (best_effort for a best-effort driver)."),
)
"""Parameters a launch argument can override (empty by default: the file's value)."""

NODES = (
    ('sim_driver_node', 'sim_driver'),
    ('dob_node', 'dob'),
    ('cdm_node', 'cdm'),
    ('qp_checker_node', 'qp_checker'),
)


def overrides(context, node: str) -> dict:
    """The launch arguments given a value, for `node` (ParameterValue, typed)."""
    out = {}
    for name, nodes, value_type, _ in OVERRIDES:
        if node in nodes and LaunchConfiguration(name).perform(context) != '':
            out[name] = ParameterValue(LaunchConfiguration(name),
                                       value_type=str if value_type == 'str' else None)
    return out


def nodes(context) -> list:
    params_file = LaunchConfiguration('params_file')
    actions = []
    for executable, name in NODES:
        actions.append(Node(
            package=PACKAGE, executable=executable, name=name, output='screen',
            parameters=[params_file, overrides(context, name)],
            condition=IfCondition(LaunchConfiguration('use_sim'))
            if name == 'sim_driver' else None,
        ))
    return actions


def generate_launch_description() -> LaunchDescription:
    record = LaunchConfiguration('record')
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, default, text in ARGUMENTS),
        *(DeclareLaunchArgument(name, default_value='', description=text + ' Empty: the '
                                'parameter file\'s value.')
          for name, _, _, text in OVERRIDES),
        OpaqueFunction(function=nodes),
        ExecuteProcess(
            cmd=[FindExecutable(name='python3'), '-m', 'cdm_ros.bag.recorder', '--ros-args',
                 '--params-file', LaunchConfiguration('params_file'),
                 '-p', ['bag:=', record]],
            name='cdm_recorder',
            output='screen',
            condition=IfCondition(PythonExpression(["'", record, "' != ''"])),
        ),
    ])
