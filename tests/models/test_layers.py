from __future__ import annotations

import torch

from ontrack.models.layers import (
    MultiHeadAttention,
    PolylineEncoder,
    TransformerLayer,
    sinusoidal_encoding,
)


def test_padded_keys_do_not_change_attention() -> None:
    attn = MultiHeadAttention(16, 4).eval()
    q, k = torch.randn(2, 5, 16), torch.randn(2, 7, 16)
    valid = torch.ones(2, 7, dtype=torch.bool)
    valid[1, 4:] = False
    out = attn(q, k, valid)
    k2 = torch.cat([k, 100 * torch.randn(2, 3, 16)], dim=1)
    valid2 = torch.cat([valid, torch.zeros(2, 3, dtype=torch.bool)], dim=1)
    torch.testing.assert_close(attn(q, k2, valid2), out)
    torch.testing.assert_close(attn(q, k[:, :4], valid[:, :4])[1], out[1])


def test_all_padded_keys_give_zero_and_finite_gradients() -> None:
    attn = MultiHeadAttention(8, 2)
    q = torch.randn(3, 4, 8, requires_grad=True)
    k = torch.randn(3, 5, 8, requires_grad=True)
    valid = torch.ones(3, 5, dtype=torch.bool)
    valid[0] = False
    out = attn(q, k, valid)
    assert torch.all(out[0] == 0)
    out.sum().backward()
    assert q.grad is not None and k.grad is not None
    assert torch.isfinite(q.grad).all() and torch.isfinite(k.grad).all()
    assert torch.all(q.grad[0] == 0) and torch.all(k.grad[0] == 0)
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in attn.parameters())


def test_leading_dims_are_preserved() -> None:
    layer = TransformerLayer(8, 2, 16).eval()
    x = torch.randn(2, 3, 4, 8)
    valid = torch.rand(2, 3, 4) > 0.3
    out = layer(x, valid)
    assert out.shape == x.shape
    flat = layer(x.reshape(6, 4, 8), valid.reshape(6, 4))
    torch.testing.assert_close(out.reshape(6, 4, 8), flat)


def test_polyline_encoder_masks_points_and_polylines() -> None:
    enc = PolylineEncoder(5, 8)
    pts = torch.randn(2, 3, 4, 5)
    valid = torch.ones(2, 3, 4, dtype=torch.bool)
    valid[0, 1, 2:] = False
    valid[1, 2] = False
    tokens, tvalid = enc(pts, valid)
    assert tokens.shape == (2, 3, 8)
    assert tvalid.tolist() == [[True, True, True], [True, True, False]]
    assert torch.all(tokens[1, 2] == 0)
    pts2 = pts.clone()
    pts2[~valid] = 1e3
    torch.testing.assert_close(enc(pts2, valid)[0], tokens)


def test_sinusoidal_encoding() -> None:
    enc = sinusoidal_encoding(10, 6, dtype=torch.float32, device=torch.device("cpu"))
    assert enc.shape == (10, 6)
    torch.testing.assert_close(enc[0], torch.tensor([0.0, 1.0, 0.0, 1.0, 0.0, 1.0]))
    assert enc.abs().max() <= 1.0
