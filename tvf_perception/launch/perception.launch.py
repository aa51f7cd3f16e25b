"""perception_node alone, for a real cell:

    ros2 launch tvf_perception perception.launch.py calibration_file:=/path/cell.yaml

Parameters: config/params/perception.yaml, and the cell's camera calibration.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tvf_perception.config_files import package_config_path


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the cell (e.g. /cell1)'),
        DeclareLaunchArgument('calibration_file',
                              description='camera calibration YAML of this cell'),
        Node(package='tvf_perception', executable='perception_node', name='perception',
             namespace=LaunchConfiguration('namespace'), output='screen',
             parameters=[str(package_config_path('tvf_perception', 'params/perception.yaml')),
                         {'calibration_file': LaunchConfiguration('calibration_file')}]),
    ])
