"""The waypoint network: the reference's layer stack, shapes, the export-safe Mish."""

import pytest
import torch

from headland.models.network import ExpMish, NetworkConfig, WaypointNet, check_input_size, parameter_count


def test_parameter_count_matches_the_reference():
    model = WaypointNet()
    assert parameter_count(model) == 72_818
    assert parameter_count(model.clustering_head) == 12_883
    assert sum(p.numel() for p in model.backbone_parameters()) == 59_935


@pytest.mark.parametrize("h, w", [(800, 800), (320, 480), (64, 64)])
def test_outputs_on_the_8px_grid(h, w):
    estimation, embedding = WaypointNet()(torch.rand(2, 1, h, w))
    assert estimation.shape == (2, 3, h // 8, w // 8)
    assert embedding.shape == (2, 3, h // 8, w // 8)
    assert estimation[:, 0].min() >= 0 and estimation[:, 0].max() <= 1
    assert estimation[:, 1:].abs().max() <= 1


def test_exp_mish_equals_mish_including_the_tails():
    x = torch.cat([torch.linspace(-30, 30, 20001), torch.tensor([-100.0, 100.0, 0.0])])
    assert torch.allclose(ExpMish()(x), torch.nn.functional.mish(x), atol=2e-6, rtol=1e-5)


def test_export_safe_network_gives_the_same_outputs():
    plain = WaypointNet()
    safe = WaypointNet(NetworkConfig(export_safe_mish=True))
    safe.load_state_dict(plain.state_dict())
    x = (torch.rand(1, 1, 160, 160) > 0.9).float()
    for a, b in zip(plain(x), safe(x), strict=True):
        assert torch.allclose(a, b, atol=1e-5)


def test_sizes_off_the_input_multiple_are_refused():
    check_input_size(800, 640)
    with pytest.raises(ValueError, match="multiples of 16"):
        check_input_size(800, 808)
