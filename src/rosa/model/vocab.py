"""ROSA's tokens in a model's vocabulary: appended to a pretrained one, with their embedding rows initialised.

The ``<act_i>`` rows start at the old vocabulary's mean plus, with ``action_embedding_init="ordinal"``, a Fourier
code of the bin index (:func:`ordinal_code`), so that neighbouring bins start similar; other new tokens
(``<image>``, ``<pad>``) start at the mean.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from transformers import LlavaForConditionalGeneration, PreTrainedModel, PreTrainedTokenizerBase

from rosa.model.families import LLAVA, Family
from rosa.model.text import SpecialIds, add_rosa_tokens


def ordinal_code(bins: int, dim: int) -> torch.Tensor:
    """``(bins, dim)`` unit-variance Fourier code of the bin index: row ``i`` is ``[cos(w_k i), sin(w_k i)]`` with
    ``w_k = pi k / (bins - 1)``, k = 1..dim/2. Dot products depend only on ``|i - j|`` and peak at ``i == j``, so
    nearby bins are similar and far ones are not."""
    k = torch.arange(1, dim // 2 + 1, dtype=torch.float64)
    ang = torch.arange(bins, dtype=torch.float64)[:, None] * (torch.pi * k / max(bins - 1, 1))[None]
    code = torch.cat([torch.cos(ang), torch.sin(ang)], dim=1) * (2**0.5)
    if code.shape[1] < dim:  # odd dim
        code = torch.cat([code, torch.zeros(bins, dim - code.shape[1], dtype=code.dtype)], dim=1)
    return code.float()


def init_action_rows(
    model: LlavaForConditionalGeneration, action_ids: Sequence[int], how: str, reference: int | None = None
) -> None:
    """Initialise the ``<act_i>`` rows of the input (and, if untied, output) embeddings.

    ``reference``: rows ``[0, reference)`` are an existing (pretrained) vocabulary; new rows start at its mean
    (plus the ordinal code at its spread). Without it (a from-scratch LM) the code alone, at the init's scale.
    """
    idx = torch.as_tensor(list(action_ids))
    with torch.no_grad():
        for emb in {model.get_input_embeddings().weight, model.get_output_embeddings().weight}:
            old = emb[:reference] if reference else emb
            base = old.mean(0, keepdim=True) if reference else torch.zeros_like(emb[:1])
            rows = base.expand(len(idx), -1).clone()
            if how == "ordinal":
                rows += ordinal_code(len(idx), emb.shape[1]).to(emb) * old.std()
            emb[idx] = rows.to(emb.dtype)


def _init_other_new_rows(model: LlavaForConditionalGeneration, old_len: int, new_ids: Sequence[int]) -> None:
    """Appended non-action tokens (<image>, <pad>) start at the mean embedding of the existing vocabulary."""
    if not new_ids:
        return
    idx = torch.tensor(sorted(new_ids))
    with torch.no_grad():
        for emb in {model.get_input_embeddings().weight, model.get_output_embeddings().weight}:
            emb[idx] = emb[:old_len].mean(0, keepdim=True).to(emb.dtype)


def extend_vocab(
    model: PreTrainedModel,
    tokenizer: PreTrainedTokenizerBase,
    bins: int,
    action_init: str,
    family: Family = LLAVA,
) -> None:
    """Append ROSA's tokens to a pretrained vocabulary and resize the embeddings; old ids are untouched."""
    old_len = len(tokenizer)
    add_rosa_tokens(tokenizer, bins, family.image_token)
    new_ids = set(range(old_len, len(tokenizer)))
    rows = model.get_input_embeddings().weight.shape[0]
    # Checkpoints often pad the embedding matrix beyond the tokenizer (Qwen2.5: 152064 rows, 151665 tokens);
    # never shrink it, only grow it when the new ids do not fit.
    if len(tokenizer) > rows:
        model.resize_token_embeddings(len(tokenizer), mean_resizing=False)
    actions = [int(i) for i in SpecialIds.of(tokenizer, bins, family.image_token).actions]
    _init_other_new_rows(model, old_len, sorted(new_ids - set(actions)))
    if new_ids & set(actions):  # a checkpoint that already has the action tokens keeps their trained rows
        init_action_rows(model, actions, action_init, reference=old_len)
