<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>incision_planner</name>
  <version>0.2.0</version>
  <description>Preoperative incision planning service: simulates a robot with an articulated tool under a remote centre of motion for each candidate incision point and returns the best one with every candidate's score.</description>
  <maintainer email="maintainers@incision-planner.org">incision planner maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every runtime dependency by its rosdep key (tests/rosdep_keys.py maps the package's imports to them;
       tests/test_package_xml.py holds the two in step). Keys marked "project" are not in ros/rosdistro: they are
       defined in rosdep/incision_planner.yaml at the repository root (README: "Dependencies with rosdep"). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- a plan bag's /tf and /tf_static (bag/schema.py carries the type's definition where it is absent) -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>incision_msgs_py</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python-fcl-pip</exec_depend>
  <!-- Clinical inputs (core/clinical/). -->
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- project keys (rosdep/incision_planner.yaml) -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-example-robot-data-pip</exec_depend>
  <exec_depend>python3-nibabel</exec_depend>
  <exec_depend>python3-pynrrd-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
