"""An inference-only form of the temporal U-Net (:class:`~cdmp.models.unet.TemporalUnet`):
the same function, in fewer and cheaper CPU operations.

What it changes (`benchmarks/bench_cascade.py` prints its time against the module's, as a
ratio):

- a convolution of kernel ``k`` is one matrix product over the unfolded horizon
  (``(B*H, C*k) @ (C*k, O)``, weights packed once): oneDNN's 1-D convolution is slower at these
  small horizons; so are the stride-2 down-sampling convolution (the same product over every
  other window) and the transposed up-sampling one (one product of the window around each
  state with both of its output taps packed side by side);
- every block's FiLM projection is one product, computed once per distinct conditioning row
  (all candidates of a problem share one);
- Mish as ``x * n / (n + 2)`` with ``n = e^x (e^x + 2)``, in place (the same function;
  torch's CPU kernel is about twice as slow on these sizes).

It holds packed copies of the weights: :func:`fast_unet` rebuilds them when any parameter
changed (its version counter or its storage moved: trained further, loaded, moved to another
device), so a module is never served stale weights (a parameter replaced by a new tensor
object is not seen: assign into it, as ``load_state_dict`` does).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cdmp.models.layers import Conv1dBlock, ResidualTemporalBlock


def mish(x: torch.Tensor) -> torch.Tensor:
    """``x * tanh(softplus(x))`` (torch's Mish to float precision), computed as
    ``x * n / (n + 2)``, ``n = e^x (e^x + 2)``; ``e^x`` is capped at ``e^20`` where Mish
    is ``x`` to float precision."""
    e = torch.exp(x.clamp(max=20.0))
    n = (e + 2.0).mul_(e)
    return n.div_(n + 2.0).mul_(x)


def _columns(h: torch.Tensor, k: int, stride: int = 1) -> tuple[torch.Tensor, int]:
    """``h (B, C, H)`` padded by ``k // 2`` each side, every ``stride``-th window of ``k``
    states -> ``(B * n, C * k)`` rows (a window's channels, each over its ``k`` states) and
    ``n``, the windows per row of the batch."""
    b, c, _ = h.shape
    if k == 1 and stride == 1:
        cols = h.transpose(1, 2)
    else:
        cols = F.pad(h, (k // 2, k // 2)).unfold(2, k, stride).permute(0, 2, 1, 3)
    n = cols.shape[1]
    return cols.reshape(b * n, c * k), n


class _Conv:
    """An ``nn.Conv1d`` with ``k // 2`` padding (stride 1 or 2) as one matrix product."""

    def __init__(self, conv: nn.Conv1d):
        w = conv.weight.detach()
        self.out, self.cin, self.k = w.shape
        self.stride = conv.stride[0]
        if conv.padding[0] != self.k // 2 or conv.dilation[0] != 1 or conv.groups != 1:
            raise ValueError("only k // 2 padding, no dilation, no groups")
        self.w = w.permute(1, 2, 0).reshape(self.cin * self.k, self.out).contiguous()
        self.b = conv.bias.detach().clone()

    def __call__(self, h: torch.Tensor) -> torch.Tensor:
        """``(B, C, H) -> (B, O, H')`` (a channels-first view of a channels-last result;
        ``H' = H`` at stride 1, ``(H - 1) // 2 + 1`` at stride 2)."""
        cols, n = _columns(h, self.k, self.stride)
        out = torch.addmm(self.b, cols, self.w)
        return out.view(h.shape[0], n, self.out).transpose(1, 2)


class _Up:
    """``nn.ConvTranspose1d(C, O, 4, stride=2, padding=1)`` (it doubles the horizon) as one
    matrix product: output ``2m`` is ``x[m] W_1 + x[m-1] W_3``, output ``2m+1`` is
    ``x[m] W_2 + x[m+1] W_0``, so both come from the window ``x[m-1], x[m], x[m+1]``
    times one packed ``(3 C, 2 O)`` matrix (zeros where a tap does not reach)."""

    def __init__(self, conv: nn.ConvTranspose1d):
        w = conv.weight.detach()  # (C, O, 4)
        shape = (conv.kernel_size[0], conv.stride[0], conv.padding[0], conv.output_padding[0])
        if shape != (4, 2, 1, 0) or conv.dilation[0] != 1 or conv.groups != 1:
            raise ValueError("only kernel 4, stride 2, padding 1")
        self.cin, self.out = w.shape[:2]
        big = w.new_zeros(self.cin, 3, 2, self.out)
        big[:, 0, 0], big[:, 1, 0] = w[:, :, 3], w[:, :, 1]
        big[:, 1, 1], big[:, 2, 1] = w[:, :, 2], w[:, :, 0]
        self.w = big.reshape(self.cin * 3, 2 * self.out)
        self.b = conv.bias.detach().repeat(2)

    def __call__(self, h: torch.Tensor) -> torch.Tensor:
        """``(B, C, H) -> (B, O, 2 H)``."""
        cols, n = _columns(h, 3)
        out = torch.addmm(self.b, cols, self.w)
        return out.view(h.shape[0], 2 * n, self.out).transpose(1, 2)


def _resample(m: nn.Module):
    """The U-Net's down- or up-sampling module in its fast form (identity stays itself)."""
    if isinstance(m, nn.Conv1d):
        return _Conv(m)
    if isinstance(m, nn.ConvTranspose1d):
        return _Up(m)
    return m


class _Block:
    """:class:`Conv1dBlock`: convolution, group norm, Mish."""

    def __init__(self, block: Conv1dBlock):
        conv, gn, _ = block.net
        self.conv, self.gn = _Conv(conv), gn

    def __call__(self, h: torch.Tensor) -> torch.Tensor:
        g = self.gn
        return mish(F.group_norm(self.conv(h), g.num_groups, g.weight, g.bias, g.eps))


class _Residual:
    """:class:`ResidualTemporalBlock` with its FiLM projection given (computed outside)."""

    def __init__(self, r: ResidualTemporalBlock):
        self.b1, self.b2 = _Block(r.b1), _Block(r.b2)
        self.skip = _Conv(r.skip) if isinstance(r.skip, nn.Conv1d) else None
        lin = r.film[1]
        self.w, self.bias, self.cout = lin.weight.detach(), lin.bias.detach(), lin.out_features // 2

    def __call__(self, h: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """``h (B, C, H)``, ``film (B or 1, 2 * C_out)`` -> ``(B, C_out, H)``."""
        x = h
        scale, shift = film[:, : self.cout, None], film[:, self.cout :, None]
        h = torch.addcmul(shift, self.b1(h), 1.0 + scale)
        return self.b2(h) + (self.skip(x) if self.skip is not None else x)


class FastUnet:
    """``FastUnet(unet)(x (B, H, D), cond (B, cond_dim), ref (B, H, R) | None) -> (B, H, D)``,
    equal to ``unet(x, cond, ref)`` to float rounding; gradients are not kept."""

    def __init__(self, unet: nn.Module):
        self.unet = unet
        self.downs = [(_Residual(a), _Residual(b), _resample(d)) for a, b, d in unet.downs]
        self.mid = (_Residual(unet.mid1), _Residual(unet.mid2))
        self.ups = [(_Residual(a), _Residual(b), _resample(u)) for a, b, u in unet.ups]
        self.final = (_Block(unet.final[0]), _Conv(unet.final[1]))
        blocks = [r for a, b, _ in self.downs for r in (a, b)] + list(self.mid)
        blocks += [r for a, b, _ in self.ups for r in (a, b)]
        self.film_w = torch.cat([r.w for r in blocks], 0).t().contiguous()
        self.film_b = torch.cat([r.bias for r in blocks])
        self.film_split = [2 * r.cout for r in blocks]
        self.params = list(unet.parameters())
        self.versions = _versions(self.params)

    def _films(self, cond: torch.Tensor) -> list[torch.Tensor]:
        """Every block's FiLM projection of ``cond (B, cond_dim)``, on its distinct rows."""
        rows, inverse = torch.unique_consecutive(cond, dim=0, return_inverse=True)
        films = torch.addmm(self.film_b, mish(rows), self.film_w)
        if 1 < len(rows) < len(cond):  # (one row broadcasts over the batch)
            films = films[inverse]
        return list(films.split(self.film_split, dim=1))

    @torch.no_grad()
    def __call__(
        self, x: torch.Tensor, cond: torch.Tensor, ref: torch.Tensor | None = None
    ) -> torch.Tensor:
        u = self.unet
        h_len = x.shape[1]
        if u.ref_dim:
            if ref is None:
                raise ValueError("this network expects reference channels")
            x = torch.cat([x, ref], dim=-1)
        h = x.transpose(1, 2)
        pad = (-h_len) % (2**u.n_down)
        if pad:
            h = F.pad(h, (0, pad), mode="replicate")
        films = iter(self._films(cond))
        skips = []
        for r1, r2, down in self.downs:
            h = r2(r1(h, next(films)), next(films))
            skips.append(h)
            h = down(h)
        h = self.mid[1](self.mid[0](h, next(films)), next(films))
        for r1, r2, up in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(r2(r1(h, next(films)), next(films)))
        block, conv = self.final
        h = conv(block(torch.cat([h, skips.pop()], dim=1)))
        return h[:, :, :h_len].transpose(1, 2)


def _versions(params: list[torch.Tensor]) -> tuple:
    """What the packed weights were made from: each parameter's storage and version."""
    return tuple((p.data_ptr(), p._version) for p in params)


def fast_unet(unet: nn.Module) -> FastUnet:
    """The module's :class:`FastUnet`, kept on it and rebuilt when a parameter changed
    (trained further, loaded, moved to another device)."""
    fast = unet.__dict__.get("_fast")
    if fast is None or fast.versions != _versions(fast.params):
        fast = FastUnet(unet)
        unet.__dict__["_fast"] = fast  # not a submodule: never saved, never moved
    return fast
