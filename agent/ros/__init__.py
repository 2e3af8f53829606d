"""ROS 2 at the agent's edge, pure: rmw_zenoh's wire contract (keys.py), the CDR of the few messages a
robot's driver publishes (cdr.py), and how they become a SensorReading (readings.py). The Zenoh side
is agent/zenoh/ros_sensors.py."""
