"""Weighting-function H-infinity, ICOV and PI controllers for inverters: synthesis core and ROS 2 node."""
