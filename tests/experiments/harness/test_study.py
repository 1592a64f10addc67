"""The paper tables' shared Experiment: its scales ask for the right VLM, and its arms make valid training configs."""

from __future__ import annotations

import pytest


def test_the_wide_vlm_scale_asks_for_its_own_bundled_vlm_and_the_default_keeps_the_first(tmp_path):
    from rosa.experiments.harness.study import Experiment, get_scale
    from rosa.pretrain import BUNDLED_DIR

    default = Experiment("unseen", get_scale("default"), results_root=tmp_path, progress=False)
    assert default.ws.pretrained(default.pre, make=False) == BUNDLED_DIR / "xs" / "final"
    wide = Experiment("unseen", get_scale("wide-vlm"), results_root=tmp_path, progress=False)
    cfg = wide.ws.pretrain_config(wide.pre)
    assert cfg.unseen_fraction == 0.5 and "slide_block" in cfg.tasks
    assert cfg.epochs == default.ws.pretrain_config(default.pre).epochs  # the same budget otherwise
    # Shipped too (made by exactly this recipe), so the scale pretrains nothing on a fresh machine.
    assert wide.ws.pretrained(wide.pre, make=False) == BUNDLED_DIR / "xs-wide" / "final"
    assert wide.out == tmp_path / "unseen-wide-vlm"


@pytest.mark.slow
def test_every_arm_of_the_default_scale_makes_a_valid_training_config(tmp_path):
    from rosa.experiments.harness.study import Experiment, get_scale

    exp = Experiment("data-scale", get_scale("default"), results_root=tmp_path, progress=False)
    d = exp.demos(10)
    for arm in (
        exp.arm("baseline", d, 0),
        exp.arm("rosa", d, 0, ratio=0.25),
        exp.arm("imagebc", d, 0, model="imagebc"),
    ):
        cfg = exp.ws.train_config(arm, exp.pre, make=False)  # TrainConfig checks its fields on construction
        assert cfg.bin_sigma == (0.0 if arm.model == "imagebc" else 16.0)
