"""H-infinity, ICOV and PI controllers for inverters: the synthesis core and its ROS 2 node."""
