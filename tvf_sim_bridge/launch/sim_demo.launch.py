"""The whole simulated cell: sim bridge, perception, executor and planner.

    ros2 launch tvf_sim_bridge sim_demo.launch.py task:=stair-2 seed:=3 policy:=tvf-large

Then, as tvf-demo does: call tvf/sim/show_goal, tvf/planner/capture_goal, tvf/sim/reset and
tvf/planner/start (std_srvs/Trigger), under the namespace if one is given. Every node reads
its package's config/params/<node>.yaml and the *_sim.yaml beside it where there is one.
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
        DeclareLaunchArgument('policy', default_value='tvf-large',
                              description='tvf-large, tvf-small, gctn or oracle'),
        cell_node('sim_bridge_node', values={'task': LaunchConfiguration('task'),
                                             'seed': LaunchConfiguration('seed')}),
        cell_node('perception_node', sim=True),
        cell_node('executor_node', sim=True),
        cell_node('planner_node', sim=True, values={'policy': LaunchConfiguration('policy')}),
    ])
