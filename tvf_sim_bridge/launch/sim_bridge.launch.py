"""sim_bridge_node alone: the simulated arm, suction cup and cameras.

    ros2 launch tvf_sim_bridge sim_bridge.launch.py task:=stair-2 seed:=3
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
        DeclareLaunchArgument('task', default_value='tower'),
        DeclareLaunchArgument('seed', default_value='0'),
        Node(package='tvf_sim_bridge', executable='sim_bridge_node', name='sim_bridge',
             namespace=LaunchConfiguration('namespace'), output='screen',
             parameters=[str(package_config_path('tvf_sim_bridge', 'params/sim_bridge.yaml')),
                         {'task': LaunchConfiguration('task'),
                          'seed': LaunchConfiguration('seed')}]),
    ])
