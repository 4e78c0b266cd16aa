"""pymavlink's mavutil in MAVLink 2 for one test, with the process left as it was after it."""

from __future__ import annotations

from types import ModuleType

import pytest


@pytest.fixture
def mavutil_v2(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """mavutil with the MAVLink 2 `common` dialect.

    mavutil chooses between the v10 and v20 dialect packages when `set_dialect` runs (also
    once at its import), by whether MAVLINK20 is in the environment; a connection then frames
    with the module chosen. So the variable is set (monkeypatch: removed again after the test)
    before `set_dialect("common")`, and mavutil's module-level dialect is restored afterwards
    too, so no later test inherits this one's choice.
    """
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    monkeypatch.setattr(mavutil, "mavlink", mavutil.mavlink)
    monkeypatch.setattr(mavutil, "current_dialect", mavutil.current_dialect)
    mavutil.set_dialect("common")
    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    assert mavutil.mavlink.__name__ == "pymavlink.dialects.v20.common"
    return mavutil
