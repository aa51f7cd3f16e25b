"""executor_node alone, for bringing a real cell up one node at a time:

    ros2 launch tvf_executor executor.launch.py robot:=fr3 namespace:=/cell1

Parameters: config/params/executor.yaml (conservative real-robot speeds), the `robot`
argument (fr3 | panda) over it. docs/real_cell_bringup.md gives the start-up order.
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
        DeclareLaunchArgument('robot', default_value='fr3', description='fr3 or panda'),
        Node(package='tvf_executor', executable='executor_node', name='executor_node',
             namespace=LaunchConfiguration('namespace'), output='screen',
             parameters=[str(package_config_path('tvf_executor', 'params/executor.yaml')),
                         {'robot': LaunchConfiguration('robot')}]),
    ])
