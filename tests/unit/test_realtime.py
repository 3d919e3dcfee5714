"""The real-time process settings: the heap is settled once the links are up, before any tick."""

import gc

from groundstation.apps.backends import RunContext, open_swarm, open_target
from groundstation.apps.cli import sim_uris
from groundstation.config import load_config
from groundstation.core.clock import VirtualClock
from groundstation.core.realtime import settle_heap
from groundstation.mission import Mission


def test_settle_heap_freezes_what_is_alive_so_full_collections_skip_it():
    keep = [[i] for i in range(10_000)]  # long-lived objects, like cflib's per-link state
    try:
        settle_heap()
        assert gc.get_freeze_count() >= len(keep)
        in_gen2 = {id(o) for o in gc.get_objects(generation=2)}
        assert not any(id(x) in in_gen2 for x in keep)  # frozen: no collection walks them any more
    finally:
        gc.unfreeze()


def test_on_connected_hooks_run_once_after_connect_and_before_the_first_tick():
    cfg = load_config("lab-s1", overrides=["mission.duration_s=1"])
    clock = VirtualClock()
    ctx = RunContext(cfg, clock)
    uris, turi = sim_uris(cfg)
    link, target = open_swarm(uris, ctx), open_target(turi, ctx)
    seen = []

    class Probe:
        def put(self, r):
            seen.append("tick")

        def event(self, e):
            pass

        def close(self):
            pass

    connect = link.connect
    link.connect = lambda timeout_s: (seen.append("connect"), connect(timeout_s))[1]
    Mission(cfg, link, target, clock, [Probe()], on_connected=[lambda: seen.append("hook")]).run()
    assert seen[:3] == ["connect", "hook", "tick"] and seen.count("hook") == 1
