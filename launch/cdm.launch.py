"""Launch the CDM pipeline: sim driver -> DOB -> CDM inference -> QP checker [-> recorder].

    ros2 launch cdm_ros cdm.launch.py [params_file:=FILE] [use_sim:=true] [record:=DIR]
        [joint_states_topic:=/joint_states] [base_ft_topic:=/base_ft] [rviz:=false]
        [robot_state_publisher:=true] [use_sim_time:=false] [seed:=] [refine:=]
        [estimate_onsets:=]
        [real_time_factor:=] [scenarios:=] [pause_s:=] [model_dir:=] [variant:=]
        [period_s:=] [pair_tolerance_s:=] [input_reliability:=]
        [composition:=separate|dob_cdm|dob_cdm_qp]

Every node reads the parameter file (default: the installed config/cdm_ros.yaml, where
every parameter is documented); a launch argument given a value overrides that
parameter in the nodes that have it (left empty, the file's value stands). The same
nodes and parameters as `cdm demo` (cdm_ros/demo.py). With ``use_sim:=false`` the
simulated driver is not started, so a real Gen3 driver can publish /joint_states and
/base_ft instead (see msg_conventions.md; input_reliability:=best_effort if it publishes
best effort). ``record:=DIR`` also records every topic into the rosbag2 DIR.

``joint_states_topic:=`` and ``base_ft_topic:=`` remap the inputs /joint_states and
/base_ft in every node (and the recorder), e.g. ``base_ft_topic:=/ft_data`` for a net F/T
driver's broadcaster. robot_state_publisher (URDF: the package's gen3.urdf, its mesh
paths made absolute file:// URIs) and, with ``rviz:=true``, RViz with the installed
rviz/cdm.rviz are started when those packages are installed; one log line otherwise.
``use_sim_time:=true`` puts every node on /clock (with ``use_sim:=false`` and
``ros2 bag play --clock BAG``: the inference timer and the recorder's bag times follow
the bag's clock; the pairing uses the header stamps in any case).
"""

# ruff: noqa: I001  (`launch` is ROS's package, not this repo's launch/ folder)
import importlib.util
import re
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, LogInfo, OpaqueFunction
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
    ('joint_states_topic', '/joint_states', 'Topic of the joint states (remaps '
                                            '/joint_states in every node).'),
    ('base_ft_topic', '/base_ft', 'Topic of the base F/T wrench (remaps /base_ft in every '
                                  'node).'),
    ('robot_state_publisher', 'true', 'Start robot_state_publisher with the package\'s '
                                      'URDF (when installed).'),
    ('rviz', 'false', 'Start RViz with rviz/cdm.rviz (when installed).'),
    ('use_sim_time', 'false', 'Every node (and the recorder) on the /clock topic\'s time: '
                              'with use_sim:=false and `ros2 bag play --clock BAG`.'),
    ('composition', 'separate', 'separate: dob_node, cdm_node, qp_checker_node as three '
                                'processes; dob_cdm: dob_node and cdm_node in one '
                                '(composed_node, the DOB\'s estimates handed over without '
                                'DDS); dob_cdm_qp: all three in one.'),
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
    ('pair_tolerance_s', ('dob', 'cdm', 'qp_checker'), '',
     'Largest stamp difference of the inputs joined into one sample (s; drivers with '
     'their own clocks).'),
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


def sim_time(context) -> dict:
    """{'use_sim_time': True} with use_sim_time:=true, else nothing (the node's default)."""
    if LaunchConfiguration('use_sim_time').perform(context).lower() == 'true':
        return {'use_sim_time': True}
    return {}


def overrides(context, node: str) -> dict:
    """The launch arguments given a value, for `node` (ParameterValue, typed)."""
    out = sim_time(context)
    for name, nodes, value_type, _ in OVERRIDES:
        if node in nodes and LaunchConfiguration(name).perform(context) != '':
            out[name] = ParameterValue(LaunchConfiguration(name),
                                       value_type=str if value_type == 'str' else None)
    return out


def remappings() -> list:
    """The input topics' remaps (launch arguments joint_states_topic, base_ft_topic)."""
    return [('/joint_states', LaunchConfiguration('joint_states_topic')),
            ('/base_ft', LaunchConfiguration('base_ft_topic'))]


def installed(package: str) -> bool:
    """Whether ROS package `package` is installed (in the ament index)."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:
        return False
    try:
        get_package_share_directory(package)
    except PackageNotFoundError:
        return False
    return True


def package_urdf() -> Path:
    """The installed cdm_ros/robot/description/gen3.urdf (inside the Python package)."""
    spec = importlib.util.find_spec(PACKAGE)
    return Path(next(iter(spec.submodule_search_locations))) / 'robot' / 'description' / \
        'gen3.urdf'


MESH = re.compile(r'(<mesh\b[^>]*\bfilename=")([^"]+)(")')


def rviz_robot_description(urdf: Path) -> str:
    """The URDF text with every relative mesh filename an absolute file:// URI (what
    robot_state_publisher's users, RViz, resolve); package:// and file:// stay. The file
    itself is unchanged (Pinocchio and MuJoCo read the relative paths)."""
    base = Path(urdf).resolve().parent

    def absolute(m: re.Match) -> str:
        name = m.group(2)
        if '://' in name:
            return m.group(0)
        return m.group(1) + (base / name).resolve().as_uri() + m.group(3)

    return MESH.sub(absolute, Path(urdf).read_text())


def viewers(context) -> list:
    """robot_state_publisher and RViz, each only when installed (one log line if not)."""
    actions = []
    if LaunchConfiguration('robot_state_publisher').perform(context).lower() == 'true':
        if installed('robot_state_publisher'):
            actions.append(Node(
                package='robot_state_publisher', executable='robot_state_publisher',
                output='screen', remappings=[('/joint_states',
                                              LaunchConfiguration('joint_states_topic'))],
                # value_type=str: launch_ros would read the XML as YAML otherwise
                parameters=[{'robot_description': ParameterValue(
                    rviz_robot_description(package_urdf()), value_type=str),
                             **sim_time(context)}]))
        else:
            actions.append(LogInfo(msg='cdm.launch.py: robot_state_publisher is not '
                                       'installed; not started (no TF of the links)'))
    if LaunchConfiguration('rviz').perform(context).lower() == 'true':
        if installed('rviz2'):
            actions.append(Node(
                package='rviz2', executable='rviz2', output='screen',
                arguments=['-d', PathJoinSubstitution([FindPackageShare(PACKAGE), 'rviz',
                                                       'cdm.rviz'])]))
        else:
            actions.append(LogInfo(msg='cdm.launch.py: rviz2 is not installed; rviz:=true '
                                       'ignored'))
    return actions


COMPOSED = {'dob_cdm': ('dob', 'cdm'), 'dob_cdm_qp': ('dob', 'cdm', 'qp_checker')}
"""The nodes composed_node runs in one process, per `composition`."""


def nodes(context) -> list:
    params_file = LaunchConfiguration('params_file')
    composition = LaunchConfiguration('composition').perform(context) or 'separate'
    if composition not in ('separate', *COMPOSED):
        raise ValueError(f"composition:={composition!r}: expected separate, "
                         f"{', '.join(COMPOSED)}")
    inside = COMPOSED.get(composition, ())
    actions = []
    for executable, name in NODES:
        if name in inside:
            continue
        actions.append(Node(
            package=PACKAGE, executable=executable, name=name, output='screen',
            parameters=[params_file, overrides(context, name)],
            remappings=remappings(),
            condition=IfCondition(LaunchConfiguration('use_sim'))
            if name == 'sim_driver' else None,
        ))
    if inside:
        # No `name`: it would rename every node of the process. Each node finds its
        # section of the parameter file by its own name; the overrides reach all of
        # them (a node ignores a parameter it does not have).
        given = {}
        for name in inside:
            given.update(overrides(context, name))
        actions.append(Node(
            package=PACKAGE, executable='composed_node', output='screen',
            arguments=['--qp-checker'] if 'qp_checker' in inside else [],
            parameters=[params_file, given], remappings=remappings()))
    return actions + viewers(context)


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
            cmd=[FindExecutable(name='python3'), '-m', 'cdm_ros.nodes.recorder_node', '--ros-args',
                 '--params-file', LaunchConfiguration('params_file'),
                 '-p', ['bag:=', record],
                 '-p', ['use_sim_time:=', LaunchConfiguration('use_sim_time')],
                 '-r', ['/joint_states:=', LaunchConfiguration('joint_states_topic')],
                 '-r', ['/base_ft:=', LaunchConfiguration('base_ft_topic')]],
            name='cdm_recorder',
            output='screen',
            condition=IfCondition(PythonExpression(["'", record, "' != ''"])),
        ),
    ])
