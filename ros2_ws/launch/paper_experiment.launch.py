"""Launch one paper experiment on a full ROS 2 Jazzy install (this repository's environment has
no ``ros2 launch``; use ``run_experiment`` there).

Build the workspace as the README says (from ``ros2_ws``: ``rosdep install --from-paths ../src
--ignore-src -y``, ``colcon build --base-paths ../src``, ``source install/setup.bash``), then, from
``ros2_ws``::

    ros2 launch launch/paper_experiment.launch.py experiment:=lcl_grid_following

Arguments: ``experiment`` (a shipped experiment's name or a YAML path; default
``grid_forming_case_iv``), ``report_dir`` (default ``reports/<experiment>-<timestamp>``),
``params_dir`` (default: ``../params`` next to this file). The launch ends when the scenario
node has written its report. Set ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` yourself if other ROS users share the network.
Unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set, the nodes get the params directory's Fast DDS
profile (``fastdds_discovery.xml``: its comment says why), as with ``run_experiment``.
"""

import os

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    RegisterEventHandler,
    SetEnvironmentVariable,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PARAMS_DIR = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "params"))
DDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # what Fast DDS 2.14 (Jazzy) reads


def generate_launch_description():
    params_dir = LaunchConfiguration("params_dir")
    plant = Node(
        package="inverter_plant",
        executable="plant_node",
        name="inverter_plant",
        parameters=[PathJoinSubstitution([params_dir, "plant.yaml"])],
        output="screen",
    )
    controller = Node(
        package="hinf_controller",
        executable="controller_node",
        name="hinf_controller",
        # As with run_experiment: the scenario asks for the experiment's design (which its
        # report child makes and keeps in the design cache), none is made at start-up.
        parameters=[
            PathJoinSubstitution([params_dir, "controller.yaml"]),
            {"synthesize_on_start": False},
        ],
        output="screen",
    )
    scenario = Node(
        package="scenario_runner",
        executable="scenario_node",
        name="scenario_runner",
        parameters=[
            PathJoinSubstitution([params_dir, "scenario.yaml"]),
            {
                "experiment": ParameterValue(LaunchConfiguration("experiment"), value_type=str),
                "report_dir": ParameterValue(LaunchConfiguration("report_dir"), value_type=str),
            },
        ],
        output="screen",
    )
    profile = []
    if not os.environ.get(DDS_PROFILE_ENV):
        profile = [
            SetEnvironmentVariable(
                DDS_PROFILE_ENV, PathJoinSubstitution([params_dir, "fastdds_discovery.xml"])
            )
        ]
    return LaunchDescription(
        [
            DeclareLaunchArgument("experiment", default_value="grid_forming_case_iv"),
            DeclareLaunchArgument("report_dir", default_value=""),
            DeclareLaunchArgument("params_dir", default_value=PARAMS_DIR),
            *profile,
            plant,
            controller,
            scenario,
            RegisterEventHandler(
                OnProcessExit(
                    target_action=scenario,
                    on_exit=[EmitEvent(event=Shutdown(reason="the scenario has ended"))],
                )
            ),
        ]
    )
