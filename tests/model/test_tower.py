import torch
from transformers import AutoConfig, AutoModel

import rosa  # noqa: F401  (registers the tower)
from rosa.model.tower import KeypointVisionConfig, KeypointVisionModel, coordinate_grid


def test_tower_outputs_keypoint_tokens_and_hidden_states():
    torch.manual_seed(0)
    cfg = KeypointVisionConfig(
        image_size=64, channels=[16, 32], strides=[2, 2], num_keypoints=8, hidden_size=24
    )
    tower = KeypointVisionModel(cfg).eval()
    x = torch.randn(3, 3, 64, 64)
    out = tower(x, output_hidden_states=-1)
    assert out.last_hidden_state.shape == (3, 8, 24)
    assert torch.equal(out.hidden_states[-1], out.last_hidden_state) and len(out.hidden_states) == 2
    xy, pooled = tower.keypoints(x)
    assert xy.shape == (3, 8, 2) and pooled.shape == (3, 8, 32)
    assert xy.abs().max() <= 1.0


def test_keypoints_follow_a_moved_image():
    """Spatial softmax keeps coordinates: a sharp detector on a lone bright pixel reports where the pixel is."""
    torch.manual_seed(0)
    cfg = KeypointVisionConfig(image_size=32, channels=[8], strides=[1], num_keypoints=1, hidden_size=8)
    tower = KeypointVisionModel(cfg).eval()
    with torch.no_grad():
        conv = tower.blocks[0].conv
        conv.weight.zero_(), conv.bias.zero_()
        conv.weight[:, 0, 1, 1] = 1.0  # every channel copies the red channel
        tower.blocks[0].norm = torch.nn.Identity()
        tower.keypoint_logits.weight.fill_(1.0), tower.keypoint_logits.bias.zero_()
        tower.log_temperature.fill_(3.0)
    for row, col in [(4, 20), (25, 9)]:
        img = torch.zeros(1, 3, 32, 32)
        img[0, 0, row, col] = 1.0
        xy, _ = tower.keypoints(img)
        grid = coordinate_grid(32, 32, img.device, img.dtype)
        assert torch.allclose(xy[0, 0], grid[:, row, col], atol=0.05), (xy, grid[:, row, col])


def test_registered_with_auto_classes(tmp_path):
    tower = KeypointVisionModel(KeypointVisionConfig(num_keypoints=4))
    tower.save_pretrained(tmp_path)
    assert isinstance(AutoConfig.from_pretrained(tmp_path), KeypointVisionConfig)
    again = AutoModel.from_pretrained(tmp_path).eval()
    x = torch.randn(1, 3, 96, 96)
    with torch.no_grad():
        torch.testing.assert_close(again(x).last_hidden_state, tower.eval()(x).last_hidden_state)


def test_import_rosa_is_cheap_and_the_tower_joins_transformers_when_it_comes(tmp_path):
    """`import rosa` loads neither torch nor transformers (seconds of start-up for `rosa --help`); a checkpoint
    with our tower still loads through plain transformers afterwards, in a fresh interpreter."""
    import subprocess
    import sys

    KeypointVisionModel(KeypointVisionConfig(num_keypoints=4)).save_pretrained(tmp_path)
    code = (
        "import sys, rosa\n"
        "assert 'torch' not in sys.modules and 'transformers' not in sys.modules, 'import rosa loaded torch'\n"
        "from transformers import AutoConfig, AutoModel\n"
        f"m = AutoModel.from_pretrained({str(tmp_path)!r})\n"
        "print(type(AutoConfig.for_model('rosa_keypoint_vision')).__name__, type(m).__name__)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["KeypointVisionConfig", "KeypointVisionModel"]
    # Without `import rosa` transformers does not know the tower: the registration is what the test sees.
    code_plain = code.replace("import sys, rosa\n", "import sys\n")
    r = subprocess.run([sys.executable, "-c", code_plain], capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "rosa_keypoint_vision" in r.stderr
