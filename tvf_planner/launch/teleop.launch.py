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

from tvf_perception.launch_nodes import cell_node, namespace_argument


def generate_launch_description():
    sim = LaunchConfiguration('sim')
    return LaunchDescription([
        namespace_argument(),
        DeclareLaunchArgument('sim', default_value='false',
                              description='true: the pybullet cell instead of a real one'),
        DeclareLaunchArgument('robot', default_value='fr3',
                              description='fr3 or panda (a real cell; the simulated arm is '
                                          'panda)'),
        # Empty on a real cell: perception_node then refuses to start, saying so.
        DeclareLaunchArgument('calibration_file', default_value='',
                              description='camera calibration YAML of a real cell'),
        DeclareLaunchArgument('output_dir', description='dataset root folder'),
        DeclareLaunchArgument('task', description='task name recorded with the episodes'),
        cell_node('sim_bridge_node', values={'task': LaunchConfiguration('task')},
                  condition=IfCondition(sim)),
        cell_node('perception_node', condition=UnlessCondition(sim),
                  values={'calibration_file': LaunchConfiguration('calibration_file'),
                          'robot': LaunchConfiguration('robot')}),
        cell_node('perception_node', sim=True, condition=IfCondition(sim)),
        cell_node('executor_node', values={'robot': LaunchConfiguration('robot')},
                  condition=UnlessCondition(sim)),
        cell_node('executor_node', sim=True, condition=IfCondition(sim)),
        cell_node('teleop_node', condition=UnlessCondition(sim),
                  values={'output_dir': LaunchConfiguration('output_dir'),
                          'task': LaunchConfiguration('task'),
                          'robot': LaunchConfiguration('robot')}),
        cell_node('teleop_node', sim=True, condition=IfCondition(sim),
                  values={'output_dir': LaunchConfiguration('output_dir'),
                          'task': LaunchConfiguration('task')}),
    ])
