"""A cell in a namespace: every node started in /cell1 (as `-r __ns:=/cell1` or a launch
file's `namespace:=/cell1` puts them) finds the others there, and an episode succeeds.

Its own module, so that the module-scoped graph of test_graph.py is gone while it runs.
"""

from diagnostic_msgs.msg import DiagnosticStatus
import pytest

from tests.integration.test_graph import run_planner, SEED
from tvf_perception import ros_interfaces

pytestmark = pytest.mark.ros


def test_a_namespaced_cell_builds_a_tower(namespaced_graph):
    graph = namespaced_graph
    status = run_planner(graph, 'tower', SEED, policy='oracle', max_steps=5)
    score = graph.evaluate()
    assert score['success'], (status, score)
    topics = {name for name, _ in graph.probe.get_topic_names_and_types()}
    for name in (ros_interfaces.HEIGHTMAP_HEIGHT_TOPIC, ros_interfaces.PICK_PLACE_TOPIC,
                 ros_interfaces.EXECUTOR_STATUS_TOPIC, ros_interfaces.JOINT_STATES_TOPIC):
        assert f'/cell1/{name}' in topics, name
    services = {name for name, _ in graph.probe.get_service_names_and_types()}
    for name in (ros_interfaces.CAPTURE_GOAL_SERVICE, ros_interfaces.SUCTION_SERVICE,
                 ros_interfaces.EXECUTOR_STOP_SERVICE):
        assert f'/cell1/{name}' in services, name
    # /diagnostics stays global; each node's health is named by its namespaced name, and
    # none is an error after a successful episode.
    latest = {status.name: status for array in graph.diagnostics.messages()
              for status in array.status}
    for node in ('sim_bridge', 'perception', 'executor_node', 'planner'):
        status = latest[f'/cell1/{node}']
        assert status.level != DiagnosticStatus.ERROR, (node, status.message)
    assert {v.key: v.value for v in latest['/cell1/sim_bridge'].values}['task'] == 'tower'
