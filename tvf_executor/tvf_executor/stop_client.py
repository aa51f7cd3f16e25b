"""The client side of the executor's stop service, for the nodes that command it.

The planner's stop and teleop's abort both end the motion the executor is running: the
executor holds the arm at its measured joint positions and keeps a held block held
(docs/real_cell_bringup.md). The request is sent without waiting for the answer, so it can
be made from any callback of a single-threaded node; the answer is logged when it comes.
"""

from typing import Callable

from std_srvs.srv import Trigger


class ExecutorStopClient:
    """Sends std_srvs/Trigger requests to the executor's stop service `service`."""

    def __init__(self, node, service: str):
        self._node = node
        self._client = node.create_client(Trigger, service)
        self.service = self._client.srv_name

    def request(self, why: str, log: Callable[[str], None]) -> str:
        """Ask the executor to stop because of `why`; returns what was done, for the caller's
        reply. A missing service is reported, never waited for."""
        if not self._client.service_is_ready():
            message = f'executor stop service {self.service} is not available'
            self._node.get_logger().error(f'{why}: {message}')
            return message
        future = self._client.call_async(Trigger.Request())

        def answered(done):
            result = done.result()
            if result is None:
                self._node.get_logger().error(f'{why}: executor stop failed: {done.exception()}')
            else:
                log(f'{why}: executor: {result.message}')
        future.add_done_callback(answered)
        return f'executor stop requested on {self.service}'
