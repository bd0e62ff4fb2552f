"""Helpers for node tests that run real rclpy in-process (STYLE.md, "Tests").

Each test gets its own :class:`rclpy.context.Context` on its own ROS domain id,
so that tests running in parallel (pytest-xdist workers) or back to back never
discover each other's participants, and waits are done by spinning an executor
until a condition holds, with a timeout, never by sleeping.

Run with the workspace environment (``make test`` or ``. scripts/env.sh``):
it sets ``RMW_IMPLEMENTATION=rmw_fastrtps_cpp`` and keeps discovery on loopback
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from typing import Callable, Iterator

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor

#: Domain ids handed to tests, inclusive. 0 (the default domain) is left to
#: anything run by hand; Fast DDS accepts ids up to 232, 100 keeps ports low.
DOMAIN_ID_MIN = 1
DOMAIN_ID_MAX = 100


def domain_id_for(test_id: str) -> int:
    """Pick the ROS domain id of one test.

    The range :data:`DOMAIN_ID_MIN`..:data:`DOMAIN_ID_MAX` is split into equal
    blocks, one per pytest-xdist worker (``PYTEST_XDIST_WORKER=gwN``,
    ``PYTEST_XDIST_WORKER_COUNT``), so tests running at the same time in
    different workers never share a domain. Inside its block a test's id comes
    from a hash of ``test_id``, so consecutive tests of one worker rarely share a
    domain either, and a test keeps its id from run to run.

    :param test_id: the pytest node id (``request.node.nodeid``).
    :return: a domain id in ``DOMAIN_ID_MIN..DOMAIN_ID_MAX``.
    """
    span = DOMAIN_ID_MAX - DOMAIN_ID_MIN + 1
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1') or 1)
    index = int(worker[2:]) if worker.startswith('gw') and worker[2:].isdigit() else 0
    block = max(span // max(workers, 1), 1)
    start = (index * block) % span
    digest = hashlib.sha256(test_id.encode()).digest()
    return DOMAIN_ID_MIN + start + int.from_bytes(digest[:4], 'big') % block


@contextlib.contextmanager
def fresh_context(domain_id: int) -> Iterator[Context]:
    """Initialise a new rclpy Context on ``domain_id`` and shut it down afterwards.

    :param domain_id: ROS domain id for every node created in this context.
    :return: a context manager yielding the initialised context.
    """
    ctx = Context()
    # The domain is a property of the context (rcl init options), so it never
    # depends on ROS_DOMAIN_ID in the environment of the test process.
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()


def spin_until(executor: Executor, predicate: Callable[[], bool], timeout: float,
               *, step: float = 0.05) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` runs out.

    :param executor: the executor holding the nodes whose callbacks must run.
    :param predicate: checked before every spin step; no arguments.
    :param timeout: longest wait, s.
    :param step: longest single ``spin_once`` wait, s; it returns sooner when a
        callback runs.
    :return: ``predicate()`` at the end: ``False`` means the timeout ran out.
    """
    deadline = time.monotonic() + timeout
    while not predicate():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return predicate()
        executor.spin_once(timeout_sec=min(step, remaining))
    return True


def call_service(executor: Executor, client, request, timeout: float):
    """Call ``client``'s service once it is up, spinning ``executor`` until the answer comes.

    :param executor: holds the client's node and the server's (in-process) node.
    :param client: an rclpy client. :param request: its request message.
    :param timeout: longest wait for the service, and then for the answer, s.
    :return: the response (the test fails if the service or the answer does not come).
    """
    assert spin_until(executor, client.service_is_ready, timeout), \
        f"no service {client.srv_name}"
    future = client.call_async(request)
    assert spin_until(executor, future.done, timeout), f"no answer from {client.srv_name}"
    return future.result()
