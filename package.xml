<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdm_ros</name>
  <version>0.1.0</version>
  <description>Contact Diffusion Model: contact localization on a Kinova Gen3 from proprioception</description>
  <maintainer email="maintainers@cdm-ros.invalid">cdm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 runtime (Jazzy) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python dependencies with Debian/Ubuntu rosdep keys -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- pip-only dependencies (rosdep pip keys); exact versions live in constraints.txt.
       Training-only deps (torch==2.13.0, onnx) are not runtime deps: see setup.py extras. -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-proxsuite-pip</exec_depend>
  <exec_depend>python3-pin-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
