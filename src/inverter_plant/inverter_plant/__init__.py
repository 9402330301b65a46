"""Simulated single-phase inverter plants (L, LCL grid-following, LC grid-forming) and their ROS 2 node."""
