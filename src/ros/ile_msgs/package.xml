<?xml version="1.0"?>
<package format="2">
  <name>ile_msgs</name>
  <version>0.1.0</version>
  <description>Messages, services and the retrain action of ile's ROS node (ile-ros).</description>
  <maintainer email="ile@localhost">ILE</maintainer>
  <license>BSD</license>
  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>message_generation</build_depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>actionlib_msgs</depend>
  <exec_depend>message_runtime</exec_depend>
</package>
