"""cflib 0.1.34's published examples, unchanged, against the simulated Crazyflie.

Each runs in its own folder with the Bitcraze venv's Python and CFLIB_URI pointing at the mock; the
checks (tools/bitcraze_tools.py EXAMPLES) are its exit code, no traceback, no "not in TOC", what it
must print (its log samples, parameter values read back, persisted/cleared), and for the flying
ones the true position sampled from the mock at 20 Hz: it reached the height it commands (less a
margin for the sampling and a slow machine: the motion commander's default 0.3 m -> 0.25 m,
0.5 / 1.0 / 1.2 m -> 0.4 / 0.9 / 1.1 m), was below 0.1 m at the end, and the ones that travel
covered their path (x extent + y extent: the figure 8 >= 2 m, the box and the motion commander
demo >= 1.5 m; 3.0, 2.0 and 2.6 m seen).
"""

from __future__ import annotations

import pytest

from tests.bitcraze.conftest import bitcraze_tools

pytestmark = pytest.mark.bitcraze


@pytest.mark.parametrize("name", [e.name for e in bitcraze_tools.EXAMPLES])
def test_a_cflib_example_runs_unchanged_against_gs_mock(tools, tools_mock, name):
    ex = tools.BY_NAME[name]
    o = tools.run_example(ex, tools_mock.uris["cf1"], tools_mock)
    detail = (
        f"{name}: {'; '.join(o.problems)}\n--- stdout (tail)\n{o.stdout[-1500:]}\n--- stderr (tail)\n{o.stderr[-2500:]}"
    )
    assert o.ok, detail
