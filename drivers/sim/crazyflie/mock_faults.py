"""The `motors` and `link` faults of `SwarmLink.inject_fault`, made real on the simulated Crazyflies
from the ground station's side (the firmware side of faults is faults.py).

    ctx.shared[FAULT_INJECTOR_KEY] = MockFaults(mock)   # groundstation.apps.hardware does this

The cflib driver hands such faults to whatever fault injector its run gives it and knows nothing of
the mock; this one sets the simulated Crazyflie's fault flag (`motor_failure`, `silent`).
"""

from __future__ import annotations

from groundstation.core.errors import NotSupportedError
from groundstation.core.types import FailMode

MOCK_FAULT_OF_MODE = {FailMode.MOTORS: ("motor_failure", True), FailMode.LINK: ("silent", True)}


class MockFaults:
    """A fault injector over a MockServer or MockProcess (anything with `uris` and `set_fault`)."""

    def __init__(self, mock):
        self._mock = mock

    def inject_fault(self, name: str, uri: str, mode: FailMode) -> None:
        """NotSupportedError unless the mock serves `name` on `uri` (a real Crazyflie can only land)."""
        if self._mock.uris.get(name) != uri:
            raise NotSupportedError(
                f"fault {mode.value!r} on {name} ({uri}) needs the simulated Crazyflie "
                f"(gs fly without radio URIs); a real one can only be made to land"
            )
        if mode not in MOCK_FAULT_OF_MODE:
            raise NotSupportedError(f"fault {mode.value!r}")
        key, value = MOCK_FAULT_OF_MODE[mode]
        self._mock.set_fault(name, key, value)
