"""The executor's shipped parameter files (config/params/executor.yaml for a real arm,
config/params/executor_sim.yaml for the pybullet bridge), read without ROS.

`sim_executor_parameters()` is what tvf-demo, the integration tests and the simulated-arm
evaluation give the executor; `executor_config(...)` turns such a dict into the core's
ExecutorConfig (parameters that are not ExecutorConfig fields, e.g. topics, are left out).
"""

from dataclasses import fields
from typing import Any, Dict

from tvf_executor.execution import ExecutorConfig
from tvf_perception.config_files import load_parameter_file, package_config_path

EXECUTOR_NODE_NAME = 'executor_node'
REAL_PARAMETER_FILE = 'params/executor.yaml'
SIM_PARAMETER_FILE = 'params/executor_sim.yaml'


def executor_parameters(file_name: str = REAL_PARAMETER_FILE) -> Dict[str, Any]:
    """The parameters that tvf_executor's config/<file_name> sets for executor_node."""
    return load_parameter_file(package_config_path('tvf_executor', file_name),
                               EXECUTOR_NODE_NAME)


def sim_executor_parameters() -> Dict[str, Any]:
    return executor_parameters(SIM_PARAMETER_FILE)


def executor_config(parameters: Dict[str, Any]) -> ExecutorConfig:
    """ExecutorConfig with the given values over its defaults."""
    names = {field.name for field in fields(ExecutorConfig)}
    return ExecutorConfig(**{k: v for k, v in parameters.items() if k in names})


def sim_executor_config() -> ExecutorConfig:
    return executor_config(sim_executor_parameters())
