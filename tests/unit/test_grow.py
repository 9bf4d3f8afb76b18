"""perception/models/grow.py: a widened lite segmenter computes what the narrow one did."""

import pytest
import torch

from perception.models.dilated import LiteDilatedNet
from perception.models.factory import build_segmenter
from perception.models.grow import widen_lite


def _trained_like(net: LiteDilatedNet, seed: int) -> LiteDilatedNet:
    """Random non-trivial weights and batch-norm statistics, as training would leave them."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if t.dtype.is_floating_point:
                t.copy_(torch.rand(t.shape, generator=g) + 0.5 if name.endswith("running_var")
                        else torch.randn(t.shape, generator=g) * 0.3)
    return net


@pytest.mark.parametrize("fine_skip", [True, False])
@pytest.mark.parametrize("width,stem", [(64, 16), (96, 24), (128, 32)])
def test_the_wider_net_gives_the_narrow_nets_logits(fine_skip, width, stem):
    old = _trained_like(LiteDilatedNet(8, fine_skip=fine_skip).eval(), 1)
    new = widen_lite(old, LiteDilatedNet(8, width=width, fine_skip=fine_skip, stem_channels=stem)).eval()
    x = torch.randn(2, 3, 64, 48, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        torch.testing.assert_close(new(x), old(x), rtol=0, atol=1e-5)
    if width > 64:  # it is wider: more weights, and the new ones are not all zero
        assert sum(p.numel() for p in new.parameters()) > sum(p.numel() for p in old.parameters())


def test_the_new_channels_learn():
    """The zeroed weights that read the new channels get gradients at once (else they would stay dead)."""
    old = _trained_like(LiteDilatedNet(8, fine_skip=True), 3)
    new = widen_lite(old, LiteDilatedNet(8, width=96, fine_skip=True, stem_channels=24)).train()
    new(torch.randn(2, 3, 64, 64)).square().mean().backward()
    reads_new = new.classifier.weight.grad[:, 16:]  # the classifier's columns of the 8 new fine channels
    assert torch.all(new.classifier.weight[:, 16:] == 0) and reads_new.abs().sum() > 0


def test_a_net_only_grows_and_keeps_its_options():
    old = LiteDilatedNet(8, width=96, fine_skip=True)
    with pytest.raises(ValueError, match="can only grow"):
        widen_lite(old, LiteDilatedNet(8, width=64, fine_skip=True))
    with pytest.raises(ValueError, match="fine_skip True vs False"):
        widen_lite(old, LiteDilatedNet(8, width=128))
    with pytest.raises(ValueError, match="8 vs 3 classes"):
        widen_lite(old, LiteDilatedNet(3, width=128, fine_skip=True))


def test_the_builder_passes_the_sizes_and_refuses_them_for_the_paper_net():
    net = build_segmenter("lite", 8, fine_skip=True, width=96, stem_channels=24)
    assert (net.width, net.stem_channels, net.classifier.in_channels) == (96, 24, 24)
    with pytest.raises(ValueError, match="options of the lite segmenter only"):
        build_segmenter("paper", 8, width=96)
    with pytest.raises(ValueError, match="width must be an even number"):
        LiteDilatedNet(8, width=63)
