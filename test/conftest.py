"""Shared pytest setup for modrobot_ros's tests.

Run the tests in the workspace environment: ``make test``, or
``. scripts/env.sh && python -m pytest test -q`` after ``scripts/setup.sh``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Iterator

import pytest

# Test helper modules (random_modules, ros_helpers, ...) are imported by name.
_TEST_DIR = str(Path(__file__).resolve().parent)
if _TEST_DIR not in sys.path:
    sys.path.insert(0, _TEST_DIR)


@pytest.fixture
def ros_context(request: pytest.FixtureRequest) -> Iterator['rclpy.context.Context']:  # noqa: F821
    """A fresh, initialised rclpy Context on a domain id of this test's own.

    The context is shut down after the test; destroy your nodes and executors
    before the test returns. The domain id is ``ctx.get_domain_id()``.
    """
    # Imported here so that tests of the plain-Python core never load rclpy.
    from ros_helpers import domain_id_for, fresh_context

    with fresh_context(domain_id_for(request.node.nodeid)) as ctx:
        yield ctx
