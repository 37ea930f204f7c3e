<!-- ile-ros on a bundle, its frames from a camera driver's topic (with build/ros/setup.sh sourced):
     roslaunch configs/ros/ile.launch bundle:=$PWD/checkpoints/my-robot camera:=/camera/image_raw -->
<launch>
  <arg name="bundle" doc="the bundle folder `ile export` wrote"/>
  <arg name="camera" default="/camera/image_raw" doc="the sensor_msgs/Image topic to recognise"/>
  <arg name="threads" default="auto" doc="compute threads: an integer, or auto (the cores other processes leave idle)"/>
  <arg name="max_rate" default="0" doc="recognitions per second at most (0: as fast as frames come)"/>
  <node name="ile" pkg="ile_ros" type="ile-ros" output="screen" required="true">
    <param name="bundle" value="$(arg bundle)"/>
    <param name="threads" value="$(arg threads)"/>
    <param name="max_rate" value="$(arg max_rate)"/>
    <param name="autosave" value="true"/>
    <remap from="image" to="$(arg camera)"/>
  </node>
</launch>
