"""Launches the covis bridge for one robot:

    ros2 launch covis_ros2 covis_bridge.launch.py robot:=robot1 \
        [params_file:=/etc/covisd/covis_bridge.yaml] [socket:=/run/covisd/covisd.sock] \
        [bev:=true] [bev_topic:=covis/bev]

`robot` is the node's namespace (topics /robot1/covis/peer_<id>/pose, /robot1/covis/bev) and
the frame prefix (robot1/base_link, robot1/covis_peer_<id>). `bev` and `bev_topic` set the
parameters `bev.enabled` and `bev.topic` (the BEV grid as nav_msgs/OccupancyGrid), over
`params_file`'s, as `socket` does.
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
        DeclareLaunchArgument("bev", default_value="true",
                              description="publish covisd's BEV grids as OccupancyGrid"),
        DeclareLaunchArgument("bev_topic", default_value="covis/bev"),
        Node(
            package="covis_ros2",
            executable="covis_bridge",
            name="covis_bridge",
            namespace=robot,
            parameters=[LaunchConfiguration("params_file"), {
                "socket": LaunchConfiguration("socket"),
                "frame_prefix": PythonExpression(["'", robot, "/'"]),
                "bev.enabled": LaunchConfiguration("bev"),  # launch_ros reads it as YAML: a bool
                "bev.topic": LaunchConfiguration("bev_topic"),
            }],
            output="screen",
        ),
    ])
