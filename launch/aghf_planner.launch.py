"""Launch the aghf_planner node with its parameters file (for colcon / ROS installs).

    ros2 launch aghf_planner aghf_planner.launch.py [params_file:=my.yaml] [namespace:=robot1]
                                                    [node_name:=aghf_planner]

Under namespace ``robot1`` the service is ``/robot1/aghf_planner/plan`` (the parameters file is
keyed ``/**``, so it applies to any name and namespace). Needs launch_ros, which the PyPI wheels
of this repo's venv do not provide; there, run
``aghf-planner-node --ros-args -r __ns:=/robot1 --params-file config/aghf_planner.yaml``.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description():
    default_params = os.path.join(
        get_package_share_directory('aghf_planner'), 'config', 'aghf_planner.yaml'
    )
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='parameters file of the aghf_planner node'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node (empty: the root)'),
        DeclareLaunchArgument('node_name', default_value='aghf_planner',
                              description='name of the node'),
        Node(
            package='aghf_planner',
            executable='aghf-planner-node',
            name=LaunchConfiguration('node_name'),
            namespace=LaunchConfiguration('namespace'),
            output='screen',
            parameters=[LaunchConfiguration('params_file')],
        ),
    ])
