"""The TVF nodes of a real Franka cell: perception, executor and planner.

    ros2 launch tvf_planner real_cell.launch.py robot:=fr3 \
        calibration_file:=/path/cell_cameras.yaml [namespace:=/cell1] [policy:=tvf-large] \
        [rviz:=true]

Start the drivers first (franka_ros2 with a JointTrajectoryController named
<robot_type>_arm_controller, the RealSense cameras, the suction driver); the executor refuses
commands, naming the topic, while nothing listens to its trajectories or the joint states
are stale. docs/real_cell_bringup.md gives the order and what happens on each fault.
`rviz:=true` also starts rviz2 in the cell's namespace with tvf_planner's config/rviz/tvf.rviz
(the heightmap, goal, imagined map and the plan's markers; docs/real_robot.md, "Operator
view").
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tvf_perception.config_files import package_config_path


def generate_launch_description():
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the cell (e.g. /cell1)'),
        DeclareLaunchArgument('robot', default_value='fr3', description='fr3 or panda'),
        DeclareLaunchArgument('calibration_file',
                              description='camera calibration YAML of this cell'),
        DeclareLaunchArgument('policy', default_value='tvf-large',
                              description='tvf-large, tvf-small or gctn'),
        DeclareLaunchArgument('rviz', default_value='false',
                              description='true: start rviz2 with the TVF operator view'),
        Node(package='tvf_perception', executable='perception_node', name='perception',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_perception', 'params/perception.yaml')),
                         {'calibration_file': LaunchConfiguration('calibration_file')}]),
        Node(package='tvf_executor', executable='executor_node', name='executor_node',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_executor', 'params/executor.yaml')),
                         {'robot': LaunchConfiguration('robot')}]),
        Node(package='tvf_planner', executable='planner_node', name='planner',
             namespace=namespace, output='screen',
             parameters=[str(package_config_path('tvf_planner', 'params/planner.yaml')),
                         {'policy': LaunchConfiguration('policy')}]),
        Node(package='rviz2', executable='rviz2', name='rviz2', namespace=namespace,
             output='screen', condition=IfCondition(LaunchConfiguration('rviz')),
             arguments=['-d', str(package_config_path('tvf_planner', 'rviz/tvf.rviz'))]),
    ])
