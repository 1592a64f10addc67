"""No computation-only marker (sites) may appear in rendered images: a policy could read the state off it."""

from __future__ import annotations

from rosa.sim import make_env


def test_every_site_is_in_a_hidden_render_group():
    env = make_env("pick_place", image_size=96)
    try:
        env.reset(seed=0)
        m = env.sim.model
        assert m.nsite > 0
        # MuJoCo's default visual options draw site groups 0-2.
        assert all(int(g) >= 3 for g in m.site_group), list(m.site_group)
    finally:
        env.close()
