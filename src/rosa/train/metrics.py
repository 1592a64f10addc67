"""Validation metrics in physical units, separately for action and state samples.

Decoding: the VLA's 7-DoF prediction comes from the **policy's own free-running constrained decoding**
(:meth:`rosa.policy.VLAPolicy.predict_bins`: greedy, 7 steps over the 256 bin tokens, each conditioned on the
model's own earlier bins), i.e. exactly what ``rosa.policy.load_policy(RUN)`` would output. Teacher-forced
constrained argmax (one forward over the labelled sequence) is kept as a diagnostic, ``tf_pos_err_m``: it
conditions each dimension on the *true* earlier bins and can read far better than the policy (on
pick_place, a model that memorised its training sequences showed 6 cm teacher-forced vs 14 cm free-running
on the same samples). Under FSDP / DeepSpeed the free-running pass is skipped and the teacher-forced read-out
is reported instead. Image-BC has no tokens: its own prediction is used, and token accuracy is not reported.

Reported per kind: ``loss`` and ``token_acc`` (teacher forced: all supervised tokens, unconstrained argmax),
``bin_acc`` (the 7 decoded bins), ``mae_x_m``/``mae_y_m``/``mae_z_m`` (metres),
``mae_roll_deg``/``mae_pitch_deg``/``mae_yaw_deg`` (degrees, circular difference), ``pos_err_m`` (Euclidean
position error, mean), ``gripper_acc`` and ``tf_pos_err_m``.
"""

from __future__ import annotations

import numpy as np

from rosa.core import ANGLE_DIMS, DIM_NAMES, GRIPPER_DIM, POSITION_DIMS, wrap_angle

_UNITS = {0: "m", 1: "m", 2: "m", 3: "deg", 4: "deg", 5: "deg"}


class KindAccumulator:
    """Sums over validation batches of one kind (action or state); :meth:`result` turns them into metrics."""

    def __init__(self) -> None:
        self.n = 0
        self.loss_sum = 0.0
        self.loss_batches = 0
        self.tok_correct = 0
        self.tok_total = 0
        self.bin_correct = 0
        self.bin_total = 0
        self.abs_err = np.zeros(6, dtype=np.float64)
        self.pos_err = 0.0
        self.grip_correct = 0
        self.n_pred = 0  # samples with a decoded 7-DoF prediction (MAE is over these)
        self.exact_correct = 0  # samples whose whole supervised answer is right (VQA)
        self.tf_pos_err = 0.0  # position error of the teacher-forced read-out (a diagnostic)
        self.n_tf = 0

    def add_predictions(self, pred: np.ndarray, true: np.ndarray) -> None:
        """``pred`` and ``true`` are ``(B, 7)`` physical vectors."""
        pred = np.asarray(pred, dtype=np.float64).reshape(-1, 7)
        true = np.asarray(true, dtype=np.float64).reshape(-1, 7)
        d = pred - true
        for a in ANGLE_DIMS:
            d[:, a] = wrap_angle(d[:, a])
        self.abs_err += np.abs(d[:, :6]).sum(axis=0)
        self.pos_err += float(np.linalg.norm(d[:, list(POSITION_DIMS)], axis=1).sum())
        self.grip_correct += int(((pred[:, GRIPPER_DIM] >= 0.5) == (true[:, GRIPPER_DIM] >= 0.5)).sum())
        self.n += len(pred)
        self.n_pred += len(pred)

    def as_vector(self) -> np.ndarray:
        return np.concatenate(
            [
                [self.n, self.loss_sum, self.loss_batches, self.tok_correct, self.tok_total],
                [
                    self.bin_correct,
                    self.bin_total,
                    self.pos_err,
                    self.grip_correct,
                    self.n_pred,
                    self.exact_correct,
                ],
                [self.tf_pos_err, self.n_tf],
                self.abs_err,
            ]
        ).astype(np.float64)

    @classmethod
    def from_vector(cls, v: np.ndarray) -> KindAccumulator:
        a = cls()
        a.n, a.loss_sum, a.loss_batches, a.tok_correct, a.tok_total = (float(x) for x in v[:5])
        a.bin_correct, a.bin_total, a.pos_err, a.grip_correct, a.n_pred, a.exact_correct = (
            float(x) for x in v[5:11]
        )
        a.tf_pos_err, a.n_tf = float(v[11]), float(v[12])
        a.abs_err = np.asarray(v[13:19], dtype=np.float64)
        return a

    def result(self) -> dict[str, float]:
        if self.n == 0:
            return {}
        out: dict[str, float] = {"n": int(self.n)}
        if self.loss_batches:
            out["loss"] = self.loss_sum / self.loss_batches
        if self.tok_total:
            out["token_acc"] = self.tok_correct / self.tok_total
        if self.bin_total:
            out["bin_acc"] = self.bin_correct / self.bin_total
        if self.exact_correct:
            out["answer_acc"] = self.exact_correct / self.n
        if self.n_pred:
            mae = self.abs_err / self.n_pred
            for d in range(6):
                scale = 1.0 if _UNITS[d] == "m" else 180.0 / np.pi
                out[f"mae_{DIM_NAMES[d]}_{_UNITS[d]}"] = float(mae[d] * scale)
            out["pos_err_m"] = self.pos_err / self.n_pred
            out["gripper_acc"] = self.grip_correct / self.n_pred
        if self.n_tf:
            out["tf_pos_err_m"] = self.tf_pos_err / self.n_tf
        return out
