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
from tvf_perception.launch_nodes import cell_node, namespace_argument


def generate_launch_description():
    return LaunchDescription([
        namespace_argument(),
        DeclareLaunchArgument('robot', default_value='fr3', description='fr3 or panda'),
        DeclareLaunchArgument('calibration_file',
                              description='camera calibration YAML of this cell'),
        DeclareLaunchArgument('policy', default_value='tvf-large',
                              description='tvf-large, tvf-small or gctn'),
        DeclareLaunchArgument('rviz', default_value='false',
                              description='true: start rviz2 with the TVF operator view'),
        cell_node('perception_node',
                  values={'calibration_file': LaunchConfiguration('calibration_file'),
                          'robot': LaunchConfiguration('robot')}),
        cell_node('executor_node', values={'robot': LaunchConfiguration('robot')}),
        cell_node('planner_node', values={'policy': LaunchConfiguration('policy'),
                                          'robot': LaunchConfiguration('robot')}),
        Node(package='rviz2', executable='rviz2', name='rviz2',
             namespace=LaunchConfiguration('namespace'), output='screen',
             condition=IfCondition(LaunchConfiguration('rviz')),
             arguments=['-d', str(package_config_path('tvf_planner', 'rviz/tvf.rviz'))]),
    ])
