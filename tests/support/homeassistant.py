"""A real Home Assistant for the bridge's tests, installed once into a cached venv.

The venv is ``HEATMPC_HA_VENV``, else ``~/.cache/heatmpc/homeassistant-<version>``, which
``.ci/run`` fills with ``python -m service.bridge.ha_instance install``. Without
it the tests that need Home Assistant are skipped, and with ``CI=true`` they fail.
"""

import os
from pathlib import Path

import pytest

from service.bridge.ha_instance import (
    MARKER,
    HomeAssistantInstance,
    HouseEntities,
    default_venv,
    venv_python,
)
from service.ports import free_port

HOUSE = HouseEntities("h1", q_max_w=3000.0)


def ha_python() -> Path:
    """The venv's python; without an installed venv, a failure in CI, else a skip."""
    venv = default_venv()
    if not (venv / MARKER).exists():
        message = (
            f"Home Assistant is not installed in {venv} "
            f"(python -m service.bridge.ha_instance install --venv {venv})"
        )
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return venv_python(venv)


def started_instance(
    config_dir: Path, houses: tuple[HouseEntities, ...] = (HOUSE,)
) -> HomeAssistantInstance:
    """Home Assistant with ``houses`` (``HOUSE``) in ``config_dir``, started and onboarded."""
    instance = HomeAssistantInstance(ha_python(), config_dir, free_port())
    instance.write_config(list(houses))
    instance.start()
    try:
        instance.onboard()
    except BaseException:
        instance.stop()
        raise
    return instance
