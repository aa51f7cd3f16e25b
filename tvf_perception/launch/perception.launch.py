"""perception_node alone, for a real cell:

    ros2 launch tvf_perception perception.launch.py calibration_file:=/path/cell.yaml

Parameters: config/params/perception.yaml, and the cell's camera calibration.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from tvf_perception.launch_nodes import cell_node, namespace_argument


def generate_launch_description():
    return LaunchDescription([
        namespace_argument(),
        DeclareLaunchArgument('calibration_file',
                              description='camera calibration YAML of this cell'),
        DeclareLaunchArgument('robot', default_value='fr3', description='fr3 or panda'),
        cell_node('perception_node',
                  values={'calibration_file': LaunchConfiguration('calibration_file'),
                          'robot': LaunchConfiguration('robot')}),
    ])
