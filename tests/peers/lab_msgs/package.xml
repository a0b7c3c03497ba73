<?xml version="1.0"?>
<!-- A stand-in for a lab's own interface package, for the recorder's foreign-topic test:
     a type heapflow does not know at compile time. -->
<package format="3">
  <name>lab_msgs</name>
  <version>0.0.1</version>
  <description>Test-only message types of a fictitious lab acquisition pipeline.</description>
  <maintainer email="heapflow@example.org">heapflow</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <depend>std_msgs</depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
</package>
