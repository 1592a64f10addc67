"""What the generic loop needs from a model family: build (or start from ``--init``), save, and read predictions.

The loop only ever calls ``model(**processor(rows)).loss``; this module is where the VLA and Image-BC differ:
how a checkpoint is started and how validation reads a prediction out of the model's output.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from peft import PeftModel
from transformers.models.llava.modeling_llava import LlavaMultiModalProjector

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.data.table import TrainingData
from rosa.model import LoraSettings, build_model, checkpoint_arch, get_preset, load_model, save_model
from rosa.model.build import add_fovea, apply_training_options
from rosa.model.checkpoint import resolve_checkpoint, vision_config_of
from rosa.model.config import ModelConfig
from rosa.model.images import ImageConfig
from rosa.model.memory import check_load_in
from rosa.model.processor import RosaProcessor
from rosa.policy import VLAPolicy
from rosa.train.config import TrainConfig
from rosa.train.loss import answer_loss, jitter_pose_inputs
from rosa.train.metrics import KindAccumulator

LORA_BASE_DIR = "lora_base"


class ModelAdapter:
    """The VLA (LLaVA emitting 7 bin tokens). Image-BC overrides the prediction read-out."""

    arch = "llava"
    # A LoRA run's base model, as its checkpoints' adapter/ names it (see rosa.model.checkpoint.save_model): the
    # --init checkpoint, or LORA_BASE_DIR in the run for a model built here. Set by build().
    lora_base: str | None = None

    def model_config(self, cfg: TrainConfig):

        mcfg = get_preset(cfg.preset)
        if mcfg.arch != self.arch:
            raise ValueError(
                f"--preset {cfg.preset!r} builds a {mcfg.arch!r} model but --model {cfg.model!r} was asked for"
            )
        if cfg.lora and mcfg.lora is None:
            mcfg = mcfg.replace(lora=LoraSettings())
        if cfg.extra:
            mcfg = mcfg.replace(**cfg.extra)
        return mcfg

    def build(self, cfg: TrainConfig, data: TrainingData) -> tuple[torch.nn.Module, Any, dict[str, Any]]:
        """``(model, processor, info)``: fresh from the preset, or ``cfg.init``'s weights with the run's bounds."""

        instructions = sorted(set(data.table.instructions))
        if cfg.init is None:
            mcfg = self.model_config(cfg)
            model, processor = build_model(mcfg, data.bounds, instructions, cfg.load_in)
            info = {"preset": cfg.preset, "init": None, "pretrained_hub_weights": mcfg.pretrained}
            # Random parts (at least the projector): the base is written into the run (write_lora_base).
            self.lora_base = f"../../{LORA_BASE_DIR}"
        elif self.arch == "llava" and not _is_rosa_start(cfg.init):
            # A VLM from elsewhere (a llava-hf save_pretrained folder or hub id): built like the preset's
            # ``llava_id``, so the ROSA tokens are appended and its processor settings are read.
            mcfg = self.model_config(cfg).replace(llava_id=str(cfg.init))
            model, processor = build_model(mcfg, data.bounds, instructions, cfg.load_in)
            info = {"preset": cfg.preset, "init": str(cfg.init), "pretrained_hub_weights": True}
            local = Path(cfg.init)
            self.lora_base = str(local.resolve()) if local.exists() else str(cfg.init)
        else:
            model, processor, info = self._from_init(cfg, data)
            self.lora_base = str(Path(info["init"]).resolve())
        info["parameters"] = int(sum(p.numel() for p in model.parameters()))
        info["trainable_parameters"] = int(sum(p.numel() for p in model.parameters() if p.requires_grad))
        return model, processor, info

    def _from_init(self, cfg: TrainConfig, data: TrainingData):
        path = resolve_checkpoint(cfg.init)
        if checkpoint_arch(path) != self.arch:
            raise ValueError(
                f"--init {cfg.init}: a {checkpoint_arch(path)!r} checkpoint, expected {self.arch!r}"
            )
        model, old = load_model(path)
        model.train()
        image, n_tokens, model_config = old.image, old.num_image_tokens, old.model_config
        fovea = (cfg.extra or {}).get("fovea")
        if fovea is not None and add_fovea(model, ModelConfig(fovea=fovea).fovea):
            # A new branch on the checkpoint's tower: more image tokens, perhaps a larger input.
            vc = model.config.vision_config
            image = ImageConfig(vc.input_resolution, old.image.mean, old.image.std)
            n_tokens = vc.num_image_tokens
            mc_old = ModelConfig.from_dict(old.model_config) if old.model_config else ModelConfig()
            model_config = mc_old.replace(fovea=fovea).to_dict()
        # The text tokenizer, image preprocessing and prompt come with the weights; the bounds are this run's.
        processor = type(old)(
            tokenizer=old.tokenizer,
            bounds=data.bounds,
            image=image,
            num_image_tokens=n_tokens,
            template=old.template,
            bins=old.bins,
            model_config=model_config,
        )
        assert isinstance(processor, RosaProcessor)
        if cfg.lora or cfg.extra:
            # Training options (LoRA, freeze_vision, ...) apply to an --init start exactly as to a fresh one.
            mc = ModelConfig.from_dict(old.model_config) if old.model_config else ModelConfig()
            if cfg.extra:
                mc = mc.replace(**cfg.extra)
            model = apply_training_options(model, mc.replace(lora=LoraSettings()) if cfg.lora else mc)
        mc = old.model_config or {}
        pretrained = any(mc.get(k) for k in ("vision_id", "lm_id", "llava_id"))
        return (
            model,
            processor,
            {"preset": mc.get("name"), "init": str(path), "pretrained_hub_weights": pretrained},
        )

    def write_lora_base(self, model: torch.nn.Module, processor: Any, run: Path) -> None:
        """For a LoRA model built here (no --init), its frozen base once into ``RUN/lora_base`` (a rosa
        checkpoint), which the checkpoints' adapter files apply to. A no-op otherwise or when it exists."""

        path = run / LORA_BASE_DIR
        if not isinstance(model, PeftModel) or self.lora_base != f"../../{LORA_BASE_DIR}" or path.is_dir():
            return
        save_model(copy.deepcopy(model).unload(), processor, path)

    def loss_fn(
        self, processor: Any, bin_sigma: float, token_noise: float = 0.0
    ) -> Callable[[torch.nn.Module, dict], torch.Tensor]:
        """The training loss of one batch. One-hot targets use LLaVA's own loss from ``labels`` (the paper's
        objective, unchanged); soft bin targets are computed here from the logits (:mod:`rosa.train.loss`).
        ``token_noise > 0`` moves the teacher-forced pose tokens of each answer by that many bins (std) before the
        forward pass (:func:`rosa.train.loss.jitter_pose_inputs`); the labels stay. The noise draws on torch's
        global RNG, whose state the trainer's resumable checkpoints carry."""

        action_ids = torch.as_tensor(_action_ids(processor))

        def loss(model: torch.nn.Module, batch: dict) -> torch.Tensor:
            if token_noise > 0:
                batch = dict(batch)
                batch["input_ids"] = jitter_pose_inputs(
                    batch["input_ids"], batch["labels"], action_ids, token_noise
                )
            if bin_sigma <= 0:
                return model(**batch).loss
            out = model(**{k: v for k, v in batch.items() if k != "labels"})
            return answer_loss(out.logits, batch["labels"], action_ids, bin_sigma)

        return loss

    @staticmethod
    def add_vision_dropout(model: torch.nn.Module, p: float) -> None:
        """Dropout ``p`` on the projector's output (the image tokens as the LM reads them) while ``model`` trains.

        A forward hook, so the architecture and checkpoints are LLaVA's own; it is a no-op in eval mode and draws
        on torch's global RNG (carried by the resumable checkpoints, like the token noise)."""

        projectors = [m for m in model.modules() if isinstance(m, LlavaMultiModalProjector)]
        if (
            len(projectors) > 1
        ):  # LoRA keeps a frozen original beside the trained copy: the trained one reads out
            projectors = [m for m in projectors if any(p.requires_grad for p in m.parameters())]
        if len(projectors) != 1:
            raise ValueError(
                f"vision_dropout: expected one LLaVA projector in the model, found {len(projectors)}"
            )
        projectors[0].register_forward_hook(lambda mod, args, out: F.dropout(out, p, training=mod.training))

    def save(
        self, model: torch.nn.Module, processor: Any, path: Path, extra: dict[str, Any], state_dict=None
    ) -> None:
        """A self-contained checkpoint (the model stage's save) plus ``extra`` JSON files, atomically."""

        if state_dict is None:
            save_model(model, processor, path, extra=extra, lora_base=self.lora_base)
            return
        # FSDP / ZeRO-3: the parameters live in shards; save the gathered full state dict instead.
        with atomic_dir(path) as tmp:
            model.save_pretrained(tmp, state_dict=state_dict, safe_serialization=True)
            processor.save_pretrained(tmp, vision_config=vision_config_of(model))
            for name, obj in extra.items():
                atomic_write_json(tmp / name, obj)

    def accumulate(
        self,
        acc: KindAccumulator,
        processor,
        outputs,
        batch: dict,
        targets: np.ndarray,
        keep: np.ndarray,
        rows: list[dict] | None = None,
        net: torch.nn.Module | None = None,
    ) -> None:
        """One validation batch (rows ``keep`` only) into ``acc``: loss and token accuracy under teacher forcing;
        the 7-DoF prediction by the policy's free-running constrained decoding when ``net`` (the unwrapped
        model) and ``rows`` are given, else by teacher-forced constrained argmax (see rosa.train.metrics)."""
        logits = outputs.logits.float()
        labels = batch["labels"]
        # Position t predicts token t + 1.
        lg, lb = logits[:, :-1], labels[:, 1:]
        sup = lb != -100
        ce = F.cross_entropy(lg.transpose(1, 2), lb.clamp(min=0), reduction="none") * sup
        per_sample = (ce.sum(1) / sup.sum(1).clamp(min=1)).cpu().numpy()
        correct = ((lg.argmax(-1) == lb) & sup).sum(1).cpu().numpy()
        n_sup = sup.sum(1).cpu().numpy()
        action_ids = torch.as_tensor(_action_ids(processor), device=lb.device)
        is_bin = torch.isin(lb, action_ids) & sup
        bins = np.zeros((len(keep), 7), dtype=np.int64)
        true_bins = np.zeros((len(keep), 7), dtype=np.int64)
        lg_bins = lg[..., action_ids]  # constrained: argmax over the bin tokens only
        for j, i in enumerate(keep):
            pos = torch.nonzero(is_bin[i]).flatten()
            if len(pos) != 7:
                raise ValueError(
                    f"validation: expected 7 action tokens in a labelled sequence, found {len(pos)}"
                )
            bins[j] = lg_bins[i, pos].argmax(-1).cpu().numpy()
            true_bins[j] = torch.searchsorted(action_ids, lb[i, pos]).cpu().numpy()
        acc.loss_sum += float(per_sample[keep].sum())
        acc.loss_batches += len(keep)
        acc.tok_correct += int(correct[keep].sum())
        acc.tok_total += int(n_sup[keep].sum())
        tf_pred = processor.decode_bins(bins)
        acc.tf_pos_err += float(np.linalg.norm(tf_pred[:, :3] - targets[keep][:, :3], axis=1).sum())
        acc.n_tf += len(keep)
        if net is not None and rows is not None:
            base = net.get_base_model() if hasattr(net, "get_base_model") else net  # LoRA: the injected model
            device = next(base.parameters()).device
            kept = [rows[int(i)] for i in keep]
            policy = VLAPolicy(base, processor, device)
            bins = policy.predict_bins([r["image"] for r in kept], [r["instruction"] for r in kept])
        acc.bin_correct += int((bins == true_bins).sum())
        acc.bin_total += bins.size
        acc.add_predictions(processor.decode_bins(bins), targets[keep])


class ImageBCAdapter(ModelAdapter):
    """Image-BC regresses the normalised pose and a gripper logit: no tokens, its prediction is read directly."""

    arch = "imagebc"

    def loss_fn(
        self, processor: Any, bin_sigma: float, token_noise: float = 0.0
    ) -> Callable[[torch.nn.Module, dict], torch.Tensor]:
        return lambda model, batch: model(**batch).loss  # MSE + BCE on its own regression output

    def accumulate(
        self,
        acc: KindAccumulator,
        processor,
        outputs,
        batch: dict,
        targets: np.ndarray,
        keep: np.ndarray,
        **_,
    ) -> None:
        pred = outputs.prediction.float()
        t = batch["targets"].to(pred.dtype)
        pose = ((pred[:, :6] - t[:, :6]) ** 2).mean(1)
        grip = F.binary_cross_entropy_with_logits(pred[:, 6], t[:, 6], reduction="none")
        per_sample = (pose + grip).cpu().numpy()
        acc.loss_sum += float(per_sample[keep].sum())
        acc.loss_batches += len(keep)
        acc.add_predictions(processor.denormalise(pred[keep].cpu().numpy()), targets[keep])


def adapter_for(cfg: TrainConfig) -> ModelAdapter:
    return ImageBCAdapter() if cfg.model == "imagebc" else ModelAdapter()


def _is_rosa_start(init: str | Path) -> bool:
    """Whether ``--init`` names a rosa checkpoint or run (else: a LLaVA-family checkpoint, local or on the hub)."""
    if not Path(init).exists():
        return False
    try:
        resolve_checkpoint(init)
    except FileNotFoundError:
        return False
    return True


def _action_ids(processor) -> np.ndarray:
    ids = np.asarray(processor.ids.actions, dtype=np.int64)
    if np.any(np.diff(ids) <= 0):  # searchsorted needs them increasing (they are appended in bin order)
        raise ValueError("validation: action token ids must be increasing in bin order")
    return ids


def check_quantised_load(cfg: TrainConfig) -> None:
    """Refuse ``load_in`` 8bit/4bit where it cannot work: no CUDA GPU or bitsandbytes, or no pretrained LM to
    quantise (a tiny preset builds its LM from config; a rosa checkpoint loads unquantised)."""
    if cfg.load_in == "full":
        return
    check_load_in(cfg.load_in, cfg.lora)
    if cfg.init is not None and _is_rosa_start(cfg.init):
        raise ValueError(
            f"load_in {cfg.load_in}: --init {cfg.init} is a rosa checkpoint, which loads unquantised; expected "
            "a LLaVA-family model (hub id or save_pretrained directory) or a preset with a pretrained LM"
        )
    if cfg.init is None:
        mc = adapter_for(cfg).model_config(cfg)  # the preset with TrainConfig.extra applied
        if not (mc.lm_id or mc.llava_id):
            raise ValueError(
                f"load_in {cfg.load_in}: preset {cfg.preset!r} builds its LM from config, so there are no "
                "pretrained weights to quantise; expected a preset with lm_id or llava_id"
            )
