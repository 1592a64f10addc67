import datasets
import numpy as np
import pytest
import torch
from PIL import Image

from rosa.core import Sample
from rosa.data.schema import FEATURES
from rosa.model import RosaProcessor, build_vla, get_preset
from rosa.model.prompt import PromptTemplate
from tests.model.helpers import INSTRUCTIONS, bounds, rows


@pytest.fixture(scope="module")
def built():
    return build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)


def test_labels_are_the_seven_action_tokens_and_eos_only(built):
    _, proc = built
    rs = rows(4)
    batch = proc(rs)
    ids, labels, mask = batch["input_ids"], batch["labels"], batch["attention_mask"]
    assert ids.shape == labels.shape == mask.shape == batch["position_ids"].shape
    for i, r in enumerate(rs):
        sup = labels[i] != -100
        assert int(sup.sum()) == 8
        assert sup[-8:].all()  # the answer is at the end (left padding)
        bins = proc.action_tokenizer.encode(r["target"])
        assert labels[i, -8:-1].tolist() == proc.ids.actions[bins].tolist()
        assert labels[i, -1] == proc.ids.eos
        assert torch.equal(labels[i][sup], ids[i][sup])
        n = int(mask[i].sum())
        assert batch["position_ids"][i, -n:].tolist() == list(range(n))
        assert (ids[i, : len(ids[i]) - n] == proc.ids.pad).all()
        assert int((ids[i] == proc.ids.image).sum()) == proc.num_image_tokens


def test_prompt_layout_instruction_then_image_then_answer(built):
    _, proc = built
    r = rows(1)[0]
    seq = proc([r])["input_ids"][0].tolist()
    text = proc.tokenizer.decode(seq[: seq.index(proc.ids.image)], skip_special_tokens=True)
    assert text == r["instruction"] + "\n"
    assert seq[0] == proc.ids.bos
    img = [i for i, t in enumerate(seq) if t == proc.ids.image]
    assert img == list(range(img[0], img[0] + proc.num_image_tokens))
    assert proc.template.render("x", 2) == "x\n<image><image>\n"


def test_inference_prompt_is_the_training_prompt_without_answer(built):
    _, proc = built
    r = rows(1)[0]
    train = proc([r])
    infer = proc.encode_prompts([r["image"]], [r["instruction"]])
    assert train["input_ids"][0, :-8].tolist() == infer["input_ids"][0].tolist()
    assert torch.equal(train["pixel_values"], infer["pixel_values"])


def test_accepts_samples_pil_and_dataset_rows(built):
    _, proc = built
    r = rows(3, size=64)
    ref = proc(r)
    samples = [
        Sample(image=x["image"], instruction=x["instruction"], target=x["target"], kind=x["kind"]) for x in r
    ]
    pil = [dict(x, image=Image.fromarray(x["image"])) for x in r]
    cols = {
        k: [x.get(k, "") for x in r] for k in ("instruction", "target", "kind", "task", "variation", "scene")
    }
    ds = datasets.Dataset.from_dict(
        {**cols, "image": [x["image"] for x in r], "episode": [0] * 3, "step": [0] * 3}, features=FEATURES
    )
    for other in (proc(samples), proc(pil), proc(list(ds)), proc(ds[0:3])):
        for k in ref:
            assert torch.equal(ref[k], other[k]), k
    assert ref["pixel_values"].shape == (3, 3, 96, 96)  # resized to the tower's size


def test_image_preprocessing_normalises_uint8(built):
    _, proc = built
    white = np.full((96, 96, 3), 255, np.uint8)
    black = np.zeros((96, 96, 3), np.uint8)
    pv = proc.preprocess_images([white, black])
    assert torch.allclose(pv[0], torch.ones(3, 96, 96)) and torch.allclose(pv[1], -torch.ones(3, 96, 96))


def test_bad_input_is_a_clear_error(built):
    _, proc = built
    r = rows(1)[0]
    with pytest.raises(ValueError, match="uint8"):
        proc([dict(r, image=r["image"].astype(np.float32))])
    with pytest.raises(KeyError, match="target"):
        proc([{"image": r["image"], "instruction": "x"}])
    with pytest.raises(ValueError, match="non-finite"):
        proc([dict(r, target=np.full(7, np.nan, np.float32))])
    with pytest.raises(ValueError, match="instruction"):
        proc([dict(r, instruction="look at <image>")])


def test_processor_save_and_reload(built, tmp_path):
    _, proc = built
    proc.save_pretrained(tmp_path)
    again = RosaProcessor.from_pretrained(tmp_path)
    assert again.bounds == proc.bounds and again.image == proc.image and again.template == PromptTemplate()
    a, b = proc(rows(3)), again(rows(3))
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(FileNotFoundError, match="rosa_processor.json"):
        RosaProcessor.from_pretrained(tmp_path / "missing")
