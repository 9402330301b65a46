"""Experiment timelines of the paper, their recording and reports, and the command that runs them through the ROS 2 stack."""
