import torch
import torch.nn.functional as F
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


# --------------------------------------------------------------------------- fovea
def _fovea_config(**kw) -> KeypointVisionConfig:
    base = dict(
        image_size=32,
        channels=[8, 16],
        strides=[2, 1],
        num_keypoints=4,
        hidden_size=16,
        fovea_tokens=3,
        fovea_crop=0.25,
        fovea_resolution=8,
        fovea_channels=[8, 8],
        input_size=64,
    )
    base.update(kw)
    return KeypointVisionConfig(**base)


def test_without_a_fovea_the_tower_has_no_new_parameters():
    """A config from before the fovea existed builds the same module: old checkpoints load unchanged."""
    old = KeypointVisionModel(KeypointVisionConfig(image_size=32, channels=[8], strides=[1], num_keypoints=2))
    assert not any("fovea" in k for k in old.state_dict())
    assert old.config.num_image_tokens == 2 and old.config.input_resolution == 32


def test_fovea_adds_tokens_after_the_keypoints():
    torch.manual_seed(0)
    cfg = _fovea_config()
    tower = KeypointVisionModel(cfg).eval()
    assert cfg.num_image_tokens == 7 and cfg.input_resolution == 64
    x = torch.randn(2, 3, 64, 64)
    out = tower(x)
    assert out.last_hidden_state.shape == (2, 7, 16)
    assert tower.last_fovea_logits is None  # kept only on request (the TCP-heatmap loss asks)
    tower.keep_fovea_logits = True
    tower(x)
    assert tower.last_fovea_logits.shape == (2, 16, 16)  # the 32 px backbone's map (stride 2)
    # The keypoint tokens are the ones the backbone computes on the input resized to image_size.
    small = F.interpolate(x, size=(32, 32), mode="bilinear", align_corners=False, antialias=True)
    _, kp = tower.embed_keypoints(*tower.keypoints(small))
    torch.testing.assert_close(out.last_hidden_state[:, :4], kp)


def test_fovea_crop_reads_the_full_resolution_image_at_its_location():
    tower = KeypointVisionModel(_fovea_config(fovea_crop=0.125, fovea_resolution=8)).eval()
    img = torch.zeros(1, 3, 64, 64)
    img[0, 1, 40:48, 16:24] = 1.0  # an 8 px green square: columns 16-23, rows 40-47
    grid = coordinate_grid(64, 64, img.device, img.dtype)
    centre = (grid[:, 43, 19] + grid[:, 44, 20]) / 2  # the square's centre
    crop = tower.fovea_crop(img, centre[None])
    assert crop.shape == (1, 3, 8, 8)
    torch.testing.assert_close(crop[0, 1], torch.ones(8, 8))  # the crop is exactly the square
    away = tower.fovea_crop(img, -centre[None])
    assert away[0, 1].abs().max() == 0


def test_fovea_location_follows_its_heatmap_and_is_differentiable():
    tower = KeypointVisionModel(_fovea_config())
    fmap = torch.zeros(1, 16, 16, 16)
    fmap[0, :, 3, 12] = 1.0
    with torch.no_grad():
        tower.fovea_logits.weight.fill_(2.0), tower.fovea_logits.bias.zero_()
    xy = tower.fovea_location(fmap)
    target = coordinate_grid(16, 16, fmap.device, fmap.dtype)[:, 3, 12]
    assert (xy[0] - target).norm() < (torch.zeros(2) - target).norm() / 2  # pulled towards the bright cell
    x = torch.randn(1, 3, 64, 64)
    out = tower(x).last_hidden_state
    (out * torch.randn_like(out)).sum().backward()  # a plain sum of LayerNorm outputs has no gradient
    assert (
        tower.fovea_logits.weight.grad.abs().sum() > 0
    )  # the crop location gets gradient through grid_sample


def test_fovea_tower_round_trips_through_auto_classes(tmp_path):
    torch.manual_seed(0)
    tower = KeypointVisionModel(_fovea_config()).eval()
    tower.save_pretrained(tmp_path / "t")
    again = AutoModel.from_pretrained(tmp_path / "t").eval()
    assert again.config.fovea_tokens == 3 and again.config.input_size == 64
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(again(x).last_hidden_state, tower(x).last_hidden_state)
