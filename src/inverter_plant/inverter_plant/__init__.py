"""Simulated single-phase inverter plants (L, LCL, LC grid-forming) and their ROS 2 node."""
