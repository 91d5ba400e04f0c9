"""Shared fixtures of the suite; the tests are grouped like the layers of ``src/``:

- ``core/``: the ROS-free core (stage model, safety, controllers, metrics, batch engine,
  parameter specs) and the check that it runs with rclpy unimportable
- ``nodes/``: the node processes over DDS, message packing and input validation
- ``recording/``: the bag writer and reader, ``bag_recorder``
- ``gcs/``: the GCS controller emulator, its protocol client and ``gcs_bridge`` against it
- ``tooling/``: ``piezo-lab`` (CLI, analysis, ros engine bags, bench, faults, docs, lint)

pytest puts this directory on ``sys.path`` (rootdir-relative ``prepend`` imports), so every
group imports the node-test helpers with ``from ros_helpers import ...``.
"""
import pytest
from ros_helpers import env_for, next_domain


@pytest.fixture
def ros_domain() -> int:
    """A fresh ROS_DOMAIN_ID for one test's graph (``ros_helpers.next_domain``)."""
    return next_domain()


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """The environment of a node process on :func:`ros_domain` (localhost discovery)."""
    return env_for(ros_domain)
