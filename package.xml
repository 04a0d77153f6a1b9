<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>eha_fdd</name>
  <version>0.1.0</version>
  <description>Real-time jam detector for electro-hydrostatic actuators (observer-based, 1 ms)</description>
  <maintainer email="eha-fdd@example.com">eha_fdd developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Keys as the rosdistro index names them (rosdep/python.yaml, jazzy/distribution.yaml);
       test/test_package_xml.py checks every import of eha_fdd/ against this list. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- the message packages of the interface contract (eha_fdd/contract.py) -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- eha_fdd/jam_status: the message package beside this one (interfaces/eha_fdd_interfaces) -->
  <exec_depend>eha_fdd_interfaces</exec_depend>
  <!-- the bench's /clock (live.publish_clock) -->
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- no Debian/Ubuntu package: pip-type keys -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <!-- Optional: `EHA_FDD_EXTRAS=1 rosdep install ...` installs them. The plots and the HTML
       report (eha-fdd plot, evaluate, validate-observers, worst-case, replay with a report) need
       matplotlib; record and replay onto topics use rosidl_runtime_py where it is installed. The
       live Foxglove bridge needs the foxglove-sdk pip package, which has no rosdep key
       (pip install foxglove-sdk). -->
  <exec_depend condition="$EHA_FDD_EXTRAS == 1">python3-matplotlib</exec_depend>
  <exec_depend condition="$EHA_FDD_EXTRAS == 1">rosidl_runtime_py</exec_depend>
  <!-- eha-fdd screen/evaluate/worst-case/table with engine dask (Debian's name; it pulls in dask) -->
  <exec_depend condition="$EHA_FDD_EXTRAS == 1">python3-distributed</exec_depend>

  <!-- the lifecycle services a manager calls (rclpy.lifecycle depends on it too) -->
  <test_depend>lifecycle_msgs</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <!-- the tests check the observer gains against python-control; the package places them with scipy -->
  <test_depend>python-control-pip</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>
  <test_depend>python3-matplotlib</test_depend>
  <test_depend>python3-websockets</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>mcap-ros2-support</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
