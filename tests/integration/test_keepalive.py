"""The cflib driver's one keepalive thread: every UAV gets its echo at 4 Hz whatever the swarm size
(regression: the round-robin slices once pinged a 2-UAV swarm at 50 Hz each), answered by our own
callback (cflib's per-answer np.percentile callback removed), the p95 reported by health()."""

import time

import pytest

from groundstation.config import load_config
from groundstation.core.clock import RealClock
from gs_drivers.cflib.link import CflibSwarmLink
from gs_drivers.cflib.settings import LinkSettings
from gs_drivers.cflib.wire import KEEPALIVE_PERIOD_S
from gs_drivers.sim.crazyflie.mock import start_mock

pytestmark = pytest.mark.integration


def test_each_uav_gets_keepalive_echoes_at_4_hz_and_health_reports_their_p95():
    cfg = load_config(uavs=2)
    with start_mock(cfg, base_port=0) as mock:
        settings = LinkSettings.from_config(cfg, mock.uris)
        link = CflibSwarmLink(mock.uris, settings, RealClock())  # in this process: its threads are read
        try:
            assert link.connect(10.0) == {"cf1": None, "cf2": None}
            time.sleep(1.0)
            n0 = [len(u.echo_rtt_s) for u in link._uavs]
            time.sleep(3.0)
            rates = [(len(u.echo_rtt_s) - n) / 3.0 for u, n in zip(link._uavs, n0)]
            # within a factor 2 of 4 Hz: a wrong period or a stopped keepalive breaks it (today 4.0 Hz exactly)
            assert all(0.5 / KEEPALIVE_PERIOD_S <= r <= 2 / KEEPALIVE_PERIOD_S for r in rates), rates
            cbs = [c.callback for u in link._uavs for c in u.cf.incoming.cb if c.port == 15 and c.channel == 0]
            assert not any(getattr(cb, "__name__", "") == "_ping_response" for cb in cbs)
            h = link.health()
            assert all(0 < h[n]["latency_p95_ms"] < 100 for n in ("cf1", "cf2"))  # today 3-5 ms: 20x
        finally:
            link.close()
