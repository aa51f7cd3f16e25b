"""executor_node alone, for bringing a real cell up one node at a time:

    ros2 launch tvf_executor executor.launch.py robot:=fr3 namespace:=/cell1

Parameters: config/params/executor.yaml (conservative real-robot speeds), the `robot`
argument (fr3 | panda) over it. docs/real_cell_bringup.md gives the start-up order.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from tvf_perception.launch_nodes import cell_node, namespace_argument


def generate_launch_description():
    return LaunchDescription([
        namespace_argument(),
        DeclareLaunchArgument('robot', default_value='fr3', description='fr3 or panda'),
        cell_node('executor_node', values={'robot': LaunchConfiguration('robot')}),
    ])
