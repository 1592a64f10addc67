"""Meta-World beside our MuJoCo: the one fix that ``metaworld`` 3.1.1 (which pins ``mujoco==3.3.0``) needs to run on
the MuJoCo we pin (``make setup`` installs it with ``--no-deps``). Bare Meta-World needs it too (``benchmarks/sim.py``).
"""

from __future__ import annotations

import numpy as np


def fix_mocap_welds() -> None:
    """Make Meta-World's ``reset_mocap_welds`` write rows of the model's own width (idempotent)."""
    # Imported here: metaworld is an optional extra, and rosa.sim imports MuJoCo only where an env is built.
    import mujoco
    from metaworld.sawyer_xyz_env import SawyerMocapBase

    if getattr(SawyerMocapBase.reset_mocap_welds, "_rosa_fixed", False):
        return

    def reset_mocap_welds(self) -> None:
        # MuJoCo >= 3.4 stores 12 numbers per weld (3.3, which metaworld pins, 11): pad Meta-World's 11.
        if self.model.nmocap > 0 and self.model.eq_data is not None:
            row = np.zeros(self.model.eq_data.shape[1])
            row[:11] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]
            for i in range(self.model.eq_data.shape[0]):
                if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                    self.model.eq_data[i] = row

    reset_mocap_welds._rosa_fixed = True  # type: ignore[attr-defined]
    SawyerMocapBase.reset_mocap_welds = reset_mocap_welds
