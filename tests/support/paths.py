"""Files the tests read: the repository's and the bundled weather."""

from pathlib import Path

from service.emulator.epw import bundled_epw

REPO = Path(__file__).resolve().parents[2]
OSLO_EPW = bundled_epw()
