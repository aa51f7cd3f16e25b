"""Node health without rclpy.init: the report, its change filter, the codec, and each node's
rules for the level (the nodes' own tests check the reports arrive on /diagnostics)."""

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest

from tvf_executor.execution import ExecutorStatus, Stamp
from tvf_executor.status import executor_health, PickHeightMonitor
from tvf_perception.node_health import (ChangeFilter, format_age, format_value, LEVEL_ERROR,
                                        LEVEL_OK, LEVEL_WARN, NEVER, NodeHealth)
from tvf_perception.node_health_messages import diagnostic_status
from tvf_perception.observation import Observation
from tvf_perception.perception_node import perception_health, STALE_HEIGHTMAP_S
from tvf_planner.runtime.planning_loop import planner_health, PlanningLoop
from tvf_sim_bridge.sim_bridge_node import sim_bridge_health

NS = 1_000_000_000


def test_a_report_is_one_line_with_text_values_in_order():
    health = NodeHealth.of(LEVEL_WARN, 'first line\n  second line\n', count=3, ratio=0.123456,
                           flag=True, missing=None, name='front')
    assert health.message == 'first line | second line'
    assert health.values == (('count', '3'), ('ratio', '0.1235'), ('flag', 'true'),
                             ('missing', ''), ('name', 'front'))
    assert health.value_dict['count'] == '3'
    assert (format_age(None), format_age(1.5), format_value(float('nan'))) == \
        (NEVER, '1.500', 'nan')
    with pytest.raises(ValueError, match='level must be one of'):
        NodeHealth(3, 'x')
    with pytest.raises(ValueError, match='level must be one of'):
        NodeHealth(True, 'x')
    with pytest.raises(ValueError, match='one line'):
        NodeHealth(LEVEL_OK, 'a\nb')
    with pytest.raises(ValueError, match='text pairs'):
        NodeHealth(LEVEL_OK, 'a', (('key', 1),))


def test_a_change_is_a_new_level_or_message_not_new_values():
    changes = ChangeFilter()
    first = NodeHealth.of(LEVEL_OK, 'idle', age_s=0.1)
    assert changes.changed(first)
    changes.published(first)
    assert not changes.changed(NodeHealth.of(LEVEL_OK, 'idle', age_s=0.7))
    assert changes.changed(NodeHealth.of(LEVEL_WARN, 'idle', age_s=0.7))
    assert changes.changed(NodeHealth.of(LEVEL_OK, 'executing lift'))


def test_the_codec_writes_level_name_hardware_and_values():
    status = diagnostic_status(NodeHealth.of(LEVEL_ERROR, 'not ready', state='idle'),
                               '/cell1/executor_node', 'fr3')
    assert (status.level, status.name, status.hardware_id, status.message) == (
        DiagnosticStatus.ERROR, '/cell1/executor_node', 'fr3', 'not ready')
    assert [(item.key, item.value) for item in status.values] == [('state', 'idle')]
    for level, expected in ((LEVEL_OK, DiagnosticStatus.OK), (LEVEL_WARN, DiagnosticStatus.WARN)):
        assert diagnostic_status(NodeHealth(level, ''), 'n', '').level == expected


def _executor(status=ExecutorStatus(), age_s=0.01, subscribers=1, last_failure=''):
    return executor_health(status, last_failure, age_s, 0.5, subscribers,
                           '/fr3_arm_controller/joint_trajectory', '/joint_states')


def test_executor_health_is_an_error_while_a_command_would_be_refused():
    healthy = _executor()
    assert (healthy.level, healthy.message) == (LEVEL_OK, 'idle')
    assert healthy.value_dict == {'state': 'idle', 'phase': '', 'last_failure': '',
                                  'joint_states_age_s': '0.010', 'trajectory_subscribers': '1'}
    both = _executor(age_s=None, subscribers=0)
    assert both.level == LEVEL_ERROR
    assert both.message == ('not ready: nothing subscribes to '
                            '/fr3_arm_controller/joint_trajectory; no joint states on '
                            '/joint_states')
    assert both.value_dict['joint_states_age_s'] == NEVER
    stale = _executor(age_s=0.6)
    assert stale.message == 'not ready: joint states on /joint_states are stale'
    # Connected: the command's own level.
    failed = ExecutorStatus('failed', 'lift', 'no grasp', Stamp(3), Stamp(4))
    assert (_executor(failed).level, _executor(failed).message) == (LEVEL_ERROR,
                                                                    'failed: no grasp')
    stopped = ExecutorStatus('stopped', 'transfer', 'stop requested', Stamp(3), Stamp(4))
    assert _executor(stopped).level == LEVEL_WARN
    executing = ExecutorStatus('executing', 'lift', '', Stamp(5))
    report = _executor(executing, last_failure='failed: no grasp')
    assert (report.level, report.message) == (LEVEL_OK, 'executing lift')
    assert report.value_dict['last_failure'] == 'failed: no grasp'


def test_grips_below_the_maps_height_pick_after_pick_turn_the_executor_health_warn():
    monitor = PickHeightMonitor(window=10, warn_count=3)
    assert monitor.summary() == 'no grips yet' and monitor.warning() == ''
    for depth in (0.0, 0.004, 0.0, 0.002):
        monitor.record(depth)
    assert monitor.summary() == '2 of the last 4 grips below the pick height (down to 4 mm)'
    report = executor_health(ExecutorStatus(), '', 0.01, 0.5, 1, '/t', '/j', monitor)
    assert (report.level, report.message) == (LEVEL_OK, 'idle')
    assert report.value_dict['pick_heights'] == monitor.summary()
    monitor.record(0.006)
    report = executor_health(ExecutorStatus(), '', 0.01, 0.5, 1, '/t', '/j', monitor)
    assert report.level == LEVEL_WARN
    assert report.message.startswith('3 of the last 5 grips below the pick height (down to '
                                     '6 mm): the map reads block tops high; check the height '
                                     'calibration')
    # A worse state keeps its own level and message.
    not_ready = executor_health(ExecutorStatus(), '', None, 0.5, 1, '/t', '/j', monitor)
    assert not_ready.level == LEVEL_ERROR and not_ready.message.startswith('not ready')
    # The window forgets: ten grips at the map's height later, none of the last ten is below.
    for _ in range(10):
        monitor.record(0.0)
    assert monitor.warning() == '' and monitor.searched == 0


def test_the_pick_height_monitor_refuses_a_threshold_beyond_its_window():
    with pytest.raises(ValueError, match='warn_count <= window'):
        PickHeightMonitor(window=3, warn_count=4)


def test_planner_health_errs_on_an_error_status_and_warns_without_a_fresh_map():
    loop = PlanningLoop()
    report = planner_health(loop, 'waiting for goal', 10 * NS, 5.0, None, '', 'tvf-large')
    assert (report.level, report.message) == (LEVEL_WARN, 'waiting for goal; no heightmap yet')
    assert report.value_dict['has_map'] == 'false' and report.value_dict['last_plan_s'] == NEVER
    observation = Observation(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32))
    loop.observe(observation, 8 * NS)
    report = planner_health(loop, 'goal captured', 10 * NS, 5.0, 1.25, '', 'tvf-large')
    assert (report.level, report.message) == (LEVEL_OK, 'goal captured')
    assert report.value_dict['map_age_s'] == '2.000'
    assert report.value_dict['last_plan_s'] == '1.250'
    report = planner_health(loop, 'running step 2', 20 * NS, 5.0, 1.25, '', 'tvf-large')
    assert (report.level, report.message) == (
        LEVEL_WARN, 'running step 2; the latest heightmap is 12.0 s old')
    error = 'error: step 2: executor failed: motion timeout'
    report = planner_health(loop, error, 10 * NS, 5.0, 1.25, error, 'tvf-large')
    assert (report.level, report.message) == (LEVEL_ERROR, error)
    assert report.value_dict['last_error'] == error


def test_perception_health_errs_on_a_refused_set_and_warns_before_a_fresh_map():
    cameras = ['front', 'left']
    report = perception_health(0, 0, '', False, None, cameras, ['front'])
    assert (report.level, report.message) == (LEVEL_WARN,
                                              "no heightmap yet (no camera_info from ['left'])")
    report = perception_health(4, 1, 'heightmap skipped: x', False, 0.2, cameras, cameras)
    assert (report.level, report.message) == (LEVEL_OK, 'fusing 2 cameras')
    report = perception_health(4, 1, 'x', False, STALE_HEIGHTMAP_S + 1, cameras, cameras)
    assert report.level == LEVEL_WARN and 'old' in report.message
    report = perception_health(4, 2, 'heightmap skipped: y', True, 0.2, cameras, cameras)
    assert (report.level, report.message) == (LEVEL_ERROR, 'heightmap skipped: y')


def test_sim_bridge_health_errs_while_silent_and_warns_on_refusals_and_lag():
    def report(**changes):
        arguments = dict(task='tower', seed=2, silent=False, camera_tick_s=0.1,
                         physics_lag_s=0.01, max_catch_up_s=0.25, last_error='')
        arguments.update(changes)
        return sim_bridge_health(**arguments)
    assert (report().level, report().message) == (LEVEL_OK, "simulating task 'tower' seed 2")
    assert report(silent=True, last_error='x').level == LEVEL_ERROR
    assert (report(last_error='rejected joint trajectory: y').message ==
            'rejected joint trajectory: y')
    assert report(camera_tick_s=0.9).level == LEVEL_WARN
    assert report(physics_lag_s=0.3).message == 'physics 0.30 s behind real time'
    assert report(camera_tick_s=None).value_dict['camera_tick_s'] == NEVER
