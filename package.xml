<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdm_ros</name>
  <version>0.1.0</version>
  <description>Contact Diffusion Model: contact localization on a Kinova Gen3 from proprioception</description>
  <!-- Placeholder team address (no maintainer named yet): replace it by a real one. -->
  <maintainer email="cdm-ros@users.noreply.github.com">cdm_ros team</maintainer>
  <license file="LICENSE">Apache-2.0</license>
  <!-- Kinova's Gen3 CAD meshes (cdm_ros/robot/description/meshes/kinova/*.STL) and the
       shells derived from them are Kinova's, under their BSD-3-Clause licence: see NOTICE. -->
  <license file="cdm_ros/robot/description/meshes/kinova/LICENSE">BSD-3-Clause</license>

  <!-- Every key below is a rosdep key of Jazzy (ros/rosdistro rosdep/base.yaml,
       rosdep/python.yaml, jazzy/distribution.yaml); test/test_package_xml.py checks them
       against the key list they were checked with and maps every import of cdm_ros/ to
       one of them. Exact versions of the pip packages live in constraints.txt. -->

  <!-- ROS 2 runtime -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>  <!-- inference/model_files.py -->
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- For seeing it only: the launch file starts each when installed and logs one line
       otherwise (cdm.launch.py robot_state_publisher:=, rviz:=) -->
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>

  <!-- Python libraries: Debian/Ubuntu packages -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>  <!-- bag/reader.py -->

  <!-- Released in Jazzy as ROS packages (their Python bindings are the `pin` and
       `proxsuite` of PyPI that setup.py names) -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>proxsuite</exec_depend>

  <!-- pip keys (rosdep installs them with pip) -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <!-- What the tests import beyond the above -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-torch</test_depend>  <!-- training code and its tests -->
  <test_depend>python3-trimesh-pip</test_depend>  <!-- test_mesh_geometry.py -->
  <test_depend>python3-skimage</test_depend>  <!-- robot/shells.py (cdm generate-robot) -->

  <!-- No Jazzy rosdep key exists for these (pip only: setup.py's extras, pinned in
       constraints.txt): onnx (training: model export, `[train]`), pymeshlab and coacd
       (`cdm generate-robot`, `[dev]`), ray (`cdm dataset` with the ray engine, `[ray]`).
       None is needed to run the nodes. Tests: test_robot_description's regeneration
       skips without pymeshlab / coacd; test_model_export needs onnx (pip install it). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
