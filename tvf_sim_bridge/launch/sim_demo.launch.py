"""The whole simulated cell: sim bridge, perception, executor and planner.

    ros2 launch tvf_sim_bridge sim_demo.launch.py task:=stair-2 seed:=3 policy:=tvf-large

Then, as tvf-demo does: call tvf/sim/show_goal, tvf/planner/capture_goal, tvf/sim/reset and
tvf/planner/start (std_srvs/Trigger), under the namespace if one is given. Every node reads
its package's config/params/<node>.yaml and the *_sim.yaml beside it where there is one.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tvf_perception.config_files import package_config_path


def generate_launch_description():
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the cell (e.g. /cell1)'),
        DeclareLaunchArgument('task', default_value='tower'),
        DeclareLaunchArgument('seed', default_value='0'),
        DeclareLaunchArgument('policy', default_value='tvf-large',
                              description='tvf-large, tvf-small, gctn or oracle'),
        Node(package='tvf_sim_bridge', executable='sim_bridge_node', name='sim_bridge',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_sim_bridge', 'params/sim_bridge.yaml')),
                         {'task': LaunchConfiguration('task'),
                          'seed': LaunchConfiguration('seed')}]),
        Node(package='tvf_perception', executable='perception_node', name='perception',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_perception', 'params/perception.yaml')),
                         str(package_config_path('tvf_perception',
                                                 'params/perception_sim.yaml')),
                         {'calibration_file': str(package_config_path('tvf_sim_bridge',
                                                                      'sim_cameras.yaml'))}]),
        Node(package='tvf_executor', executable='executor_node', name='executor_node',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_executor', 'params/executor.yaml')),
                         str(package_config_path('tvf_executor',
                                                 'params/executor_sim.yaml'))]),
        Node(package='tvf_planner', executable='planner_node', name='planner',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_planner', 'params/planner.yaml')),
                         {'policy': LaunchConfiguration('policy')}]),
    ])
