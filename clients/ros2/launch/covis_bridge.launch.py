"""Launches the covis bridge for one robot:

    ros2 launch covis_ros2 covis_bridge.launch.py robot:=robot1 \
        [params_file:=/etc/covisd/covis_bridge.yaml] [socket:=/run/covisd/covisd.sock]

`robot` is the node's namespace (topics /robot1/covis/peer_<id>/pose) and the frame prefix
(robot1/base_link, robot1/covis_peer_<id>).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("covis_ros2"), "config",
                                  "covis_bridge.yaml")
    robot = LaunchConfiguration("robot")
    return LaunchDescription([
        DeclareLaunchArgument("robot", description="namespace and frame prefix, e.g. robot1"),
        DeclareLaunchArgument("params_file", default_value=default_params),
        DeclareLaunchArgument("socket", default_value="/run/covisd/covisd.sock"),
        Node(
            package="covis_ros2",
            executable="covis_bridge",
            name="covis_bridge",
            namespace=robot,
            parameters=[LaunchConfiguration("params_file"), {
                "socket": LaunchConfiguration("socket"),
                "frame_prefix": PythonExpression(["'", robot, "/'"]),
            }],
            output="screen",
        ),
    ])
