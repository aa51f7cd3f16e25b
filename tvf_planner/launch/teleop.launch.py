"""Recording demonstrations by hand: perception, executor and teleop on a real cell (or
with `sim:=true`, on the sim bridge, which this launch file then starts too).

    ros2 launch tvf_planner teleop.launch.py output_dir:=/data/demos task:=tower \
        calibration_file:=/path/cell_cameras.yaml [robot:=fr3] [namespace:=/cell1]

Pick and place with RViz "Publish Point" (/clicked_point; remap it into a namespace) or
clicks on the heightmap image in rqt_image_view.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tvf_perception.config_files import package_config_path


def generate_launch_description():
    namespace = LaunchConfiguration('namespace')
    sim = LaunchConfiguration('sim')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the cell (e.g. /cell1)'),
        DeclareLaunchArgument('sim', default_value='false',
                              description='true: the pybullet cell instead of a real one'),
        DeclareLaunchArgument('robot', default_value='fr3',
                              description='fr3 or panda (a real cell)'),
        # Empty on a real cell: perception_node then refuses to start, saying so.
        DeclareLaunchArgument('calibration_file', default_value='',
                              description='camera calibration YAML of a real cell'),
        DeclareLaunchArgument('output_dir', description='dataset root folder'),
        DeclareLaunchArgument('task', description='task name recorded with the episodes'),
        Node(package='tvf_sim_bridge', executable='sim_bridge_node', name='sim_bridge',
             namespace=namespace, output='screen', condition=IfCondition(sim),
             parameters=[str(package_config_path('tvf_sim_bridge', 'params/sim_bridge.yaml')),
                         {'task': LaunchConfiguration('task')}]),
        Node(package='tvf_perception', executable='perception_node', name='perception',
             namespace=namespace, output='screen', condition=UnlessCondition(sim),
             parameters=[str(package_config_path('tvf_perception', 'params/perception.yaml')),
                         {'calibration_file': LaunchConfiguration('calibration_file')}]),
        Node(package='tvf_perception', executable='perception_node', name='perception',
             namespace=namespace, output='screen', condition=IfCondition(sim),
             parameters=[str(package_config_path('tvf_perception', 'params/perception.yaml')),
                         str(package_config_path('tvf_perception',
                                                 'params/perception_sim.yaml')),
                         {'calibration_file': str(package_config_path('tvf_sim_bridge',
                                                                      'sim_cameras.yaml'))}]),
        Node(package='tvf_executor', executable='executor_node', name='executor_node',
             namespace=namespace, output='screen', condition=UnlessCondition(sim),
             parameters=[str(package_config_path('tvf_executor', 'params/executor.yaml')),
                         {'robot': LaunchConfiguration('robot')}]),
        Node(package='tvf_executor', executable='executor_node', name='executor_node',
             namespace=namespace, output='screen', condition=IfCondition(sim),
             parameters=[str(package_config_path('tvf_executor', 'params/executor.yaml')),
                         str(package_config_path('tvf_executor',
                                                 'params/executor_sim.yaml'))]),
        Node(package='tvf_planner', executable='teleop_node', name='teleop',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_planner', 'params/teleop.yaml')),
                         {'output_dir': LaunchConfiguration('output_dir'),
                          'task': LaunchConfiguration('task')}]),
    ])
