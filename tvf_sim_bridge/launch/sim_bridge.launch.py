"""sim_bridge_node alone: the simulated arm, suction cup and cameras.

    ros2 launch tvf_sim_bridge sim_bridge.launch.py task:=stair-2 seed:=3
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from tvf_perception.launch_nodes import cell_node, namespace_argument


def generate_launch_description():
    return LaunchDescription([
        namespace_argument(),
        DeclareLaunchArgument('task', default_value='tower'),
        DeclareLaunchArgument('seed', default_value='0'),
        cell_node('sim_bridge_node', values={'task': LaunchConfiguration('task'),
                                             'seed': LaunchConfiguration('seed')}),
    ])
