"""The sim:// link's delayed state: the one-latency fast path gives the general path's bits."""

import numpy as np

from gs_drivers.sim.backend import SimSwarmLink


def _link(latency_s):
    link = SimSwarmLink.__new__(SimSwarmLink)  # only the delay line's fields
    link.latency_s = np.asarray(latency_s, float)
    link._idx = np.array([1, 0])  # link order differs from fleet order
    link._hist_t, link._hist_p, link._hist_v = [], [], []
    return link


def test_one_latency_on_every_link_gives_the_per_link_result_bit_for_bit():
    rng = np.random.default_rng(3)
    same_a, same_b, mixed = _link([0.03, 0.03]), _link([0.07, 0.07]), _link([0.03, 0.07])
    for k in range(60):
        t = 0.05 * k + 0.001 * rng.random()
        pos, vel = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
        pa, va = same_a._delayed(t, pos, vel)
        pb, vb = same_b._delayed(t, pos, vel)
        pm, vm = mixed._delayed(t, pos, vel)
        # mixed: link 0 (fleet row 1) has latency 0.03, link 1 (fleet row 0) 0.07
        assert pa[1].tobytes() == pm[1].tobytes() and va[1].tobytes() == vm[1].tobytes()
        assert pb[0].tobytes() == pm[0].tobytes() and vb[0].tobytes() == vm[0].tobytes()
