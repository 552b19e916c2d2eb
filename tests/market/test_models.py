import pytest
import torch

from seqpgm.errors import ConfigError
from seqpgm.market.models import ALSTM, DARNN, LSTM, build_model
from seqpgm.market.models.darnn import InputAttentionEncoder


@pytest.mark.parametrize("name", ["lstm", "alstm", "darnn"])
def test_logits_shape_and_gradients(name):
    torch.manual_seed(0)
    model = build_model(name, n_features=6, target_index=3, lag=10, n_classes=3, hidden=8)
    x = torch.randn(4, 10, 6, requires_grad=True)
    logits = model(x)
    assert logits.shape == (4, 3)
    logits.sum().backward()
    assert all(p.grad is not None for p in model.parameters())


@pytest.mark.parametrize("name", ["lstm", "alstm", "darnn"])
def test_the_last_step_of_the_window_is_used(name):
    """The prediction is for the bar after the window, from all of it: the last step counts."""
    torch.manual_seed(0)
    model = build_model(name, 6, 3, 10, 3, hidden=8).eval()
    x = torch.randn(2, 10, 6)
    changed = x.clone()
    changed[:, -1] += 1.0
    assert not torch.allclose(model(x), model(changed))
    if name != "lstm":  # the close alone, at the last step, reaches the output too
        changed = x.clone()
        changed[:, -1, 3] += 1.0
        assert not torch.allclose(model(x), model(changed))


def test_darnn_attention_is_a_distribution():
    torch.manual_seed(0)
    model = DARNN(6, 3, 10, 3, hidden=8).eval()
    alpha, beta = model.attention(torch.randn(5, 10, 6))
    assert alpha.shape == (5, 10, 5) and beta.shape == (5, 10, 10)
    torch.testing.assert_close(alpha.sum(-1), torch.ones(5, 10))
    torch.testing.assert_close(beta.sum(-1), torch.ones(5, 10))
    assert ALSTM(6, 3, 3, hidden=8).attention(torch.randn(5, 10, 6)).shape == (5, 10, 10)


def test_input_attention_scores_are_bounded_by_the_tanh():
    """e = v_eᵀ tanh(…) lies in ±‖v_e‖₁, so no series can take all the attention however
    large it is; without the tanh a 1e6-sized series would."""
    torch.manual_seed(0)
    encoder = InputAttentionEncoder(n_driving=3, lag=8, hidden=4)
    x = torch.randn(2, 8, 3)
    x[:, :, 0] *= 1e6
    _, alpha = encoder(x)
    bound = 2 * encoder.v_e.weight.abs().sum()
    ratio = alpha.max(-1).values / alpha.min(-1).values
    assert (ratio <= torch.exp(bound) * (1 + 1e-5)).all()


def test_darnn_needs_a_driving_series():
    with pytest.raises(ConfigError, match="driving series"):
        build_model("darnn", 1, 0, 10, 3)
    with pytest.raises(ConfigError, match="model must be one of"):
        build_model("transformer", 6, 3, 10, 3)


def test_default_sizes_follow_the_thesis():
    darnn = build_model("darnn", 6, 3, 20, 3)
    assert darnn.encoder.cell.hidden_size == 128 and darnn.decoder.cell.hidden_size == 128
    assert darnn.dropout.p == 0.0
    assert isinstance(build_model("lstm", 6, 3, 20, 2), LSTM)


def test_models_can_fit_a_learnable_rule():
    """A rule visible in the window (sign of the last close change) is learned quickly."""
    torch.manual_seed(0)
    x = torch.randn(512, 6, 3)
    y = (x[:, -1, 0] > x[:, -2, 0]).long()
    for name in ("lstm", "alstm", "darnn"):
        model = build_model(name, 3, 0, 6, 2, hidden=16, dropout=0.0)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
        for _ in range(60):
            loss = torch.nn.functional.cross_entropy(model(x), y)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        accuracy = (model(x).argmax(1) == y).float().mean()
        assert accuracy > 0.85, (name, accuracy)
