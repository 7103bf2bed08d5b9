"""SMuCo's networks and the math of its objective (Section 3.3, Appendix A.1-A.2).

One encoder and one decoder per view, the product of experts that fuses the V view
posteriors into the joint posterior of z_t (Figure 3), the learned prior
r_phi(z_t | z_{t-1}, a_{t-1}) of Theorem 3.1, and the three loss terms of Eq. 8 as pure
functions. How each term is read from its equation is argued in docs/smuco.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from algorithms.common.encoder import weight_init
from algorithms.common.sac import mlp

CONV_LAYERS = 3
"""Convolutions in each view's encoder and transposed convolutions in its decoder
(Appendix A.2: 3x3 kernels, stride 2, padding 1)."""
MIN_DECODER_VAR = 1e-6
"""Floor on a fitted likelihood variance (a standard deviation of 1e-3 on x/255 - 0.5)."""


@dataclass(frozen=True)
class Gaussian:
    """A diagonal Gaussian over the last axis: mean and variance of the same shape."""

    mean: torch.Tensor
    var: torch.Tensor

    def rsample(self) -> torch.Tensor:
        """A reparameterized sample (Kingma and Welling, 2014): gradients reach mean and var."""
        return self.mean + self.var.sqrt() * torch.randn_like(self.mean)

    def __getitem__(self, index) -> Gaussian:
        return Gaussian(self.mean[index], self.var[index])

    def unflatten(self, dim: int, sizes: tuple[int, ...]) -> Gaussian:
        return Gaussian(self.mean.unflatten(dim, sizes), self.var.unflatten(dim, sizes))


def standard_normal_like(x: torch.Tensor) -> Gaussian:
    return Gaussian(torch.zeros_like(x), torch.ones_like(x))


def kl_normal(q: Gaussian, p: Gaussian) -> torch.Tensor:
    """KL(q || p) between diagonal Gaussians in closed form, summed over the last axis."""
    return 0.5 * ((p.var / q.var).log() + (q.var + (q.mean - p.mean).pow(2)) / p.var - 1.0).sum(-1)


def product_of_experts(experts: Gaussian, dim: int = -2) -> Gaussian:
    """The product of Gaussian experts along `dim`, itself Gaussian (Section 3.3, Figure 3).

    Inverse-variance weighting: the joint precision is the sum of the experts' precisions
    and the joint mean is the precision-weighted average of their means.
    """
    precision = experts.var.reciprocal()
    var = precision.sum(dim).reciprocal()
    mean = (experts.mean * precision).sum(dim) * var
    return Gaussian(mean, var)


def _variance(raw: torch.Tensor, min_var: float) -> torch.Tensor:
    # Softplus keeps the variance positive and smooth; the floor bounds each expert's
    # precision so that one view cannot take an infinite weight in the product.
    return F.softplus(raw) + min_var


class ViewEncoder(nn.Module):
    """One view's expert q^v(z_t | o_t^v): images (N, C, s, s) in [0, 255] -> Gaussian (N, D).

    Appendix A.2: three 3x3 convolutions (stride 2, padding 1, ReLU), a fully connected
    layer to `fc_dim` features, and two heads giving the D-dim mean and variance.
    """

    def __init__(
        self,
        view_shape: tuple[int, int, int],
        latent_dim: int,
        fc_dim: int,
        num_filters: int,
        min_var: float,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = view_shape[0]
        for _ in range(CONV_LAYERS):
            layers += [nn.Conv2d(channels, num_filters, 3, stride=2, padding=1), nn.ReLU()]
            channels = num_filters
        self.convs = nn.Sequential(*layers)
        with torch.no_grad():
            sizes, x = [view_shape[1:]], torch.zeros(1, *view_shape)
            for layer in self.convs:
                x = layer(x)
                if isinstance(layer, nn.Conv2d):
                    sizes.append(tuple(x.shape[-2:]))
        self.sizes: list[tuple[int, int]] = sizes
        """Spatial sizes of the input and after each convolution, for the decoder to mirror."""
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(x[0].numel(), fc_dim), nn.ReLU())
        self.mean_head = nn.Linear(fc_dim, latent_dim)
        self.var_head = nn.Linear(fc_dim, latent_dim)
        self.min_var = min_var
        self.apply(weight_init)

    def forward(self, views: torch.Tensor) -> Gaussian:
        h = self.fc(self.convs(views / 255.0 - 0.5))
        return Gaussian(self.mean_head(h), _variance(self.var_head(h), self.min_var))


class ViewDecoder(nn.Module):
    """One view's likelihood mean: z (N, input_dim) -> images (N, C, s, s) on the scale
    x/255 - 0.5 (input_dim: z_t's D, or more when the likelihood also reads z_{t-1}, a_{t-1}).

    Appendix A.2: a fully connected layer, then three 3x3 transposed convolutions (stride 2,
    padding 1; 32 channels, the last one giving the view's channels). The fully connected
    layer fills the grid of the encoder's last convolution (num_filters x 8 x 8 = 2048 at
    64-px views, the paper's number) and each transposed convolution restores the size the
    matching convolution had, so every view size comes back exactly.
    """

    def __init__(
        self,
        view_shape: tuple[int, int, int],
        sizes: list[tuple[int, int]],
        input_dim: int,
        num_filters: int,
    ) -> None:
        super().__init__()
        self.num_filters = num_filters
        self.grid = sizes[-1]
        self.out_sizes = sizes[-2::-1]  # the sizes to restore, last convolution first
        self.fc = nn.Sequential(
            nn.Linear(input_dim, num_filters * self.grid[0] * self.grid[1]), nn.ReLU()
        )
        out_channels = [num_filters] * (CONV_LAYERS - 1) + [view_shape[0]]
        self.deconvs = nn.ModuleList(
            nn.ConvTranspose2d(num_filters, c, 3, stride=2, padding=1) for c in out_channels
        )
        self.apply(weight_init)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).view(-1, self.num_filters, *self.grid)
        for i, (deconv, size) in enumerate(zip(self.deconvs, self.out_sizes, strict=True)):
            h = deconv(h, output_size=size)
            if i < CONV_LAYERS - 1:
                h = F.relu(h)
        return h


class LatentPrior(nn.Module):
    """The learned prior r_phi(z_t | z_{t-1}, a_{t-1}) of Theorem 3.1: an MLP giving a
    diagonal Gaussian (two hidden layers; our choice, the paper gives no architecture)."""

    def __init__(self, latent_dim: int, action_dim: int, hidden_dim: int, min_var: float) -> None:
        super().__init__()
        self.net = mlp(latent_dim + action_dim, hidden_dim, 2 * latent_dim)
        self.min_var = min_var
        self.apply(weight_init)

    def forward(self, z_prev: torch.Tensor, a_prev: torch.Tensor) -> Gaussian:
        mean, raw = self.net(torch.cat([z_prev, a_prev], dim=-1)).chunk(2, dim=-1)
        return Gaussian(mean, _variance(raw, self.min_var))


class SMuCoModel(nn.Module):
    """The representation model: V view encoders fused by a product of experts, V view
    decoders, and the latent prior. Views arrive as (N, V, C, s, s) floats in [0, 255]."""

    def __init__(
        self,
        view_shape: tuple[int, int, int],
        num_views: int,
        action_dim: int,
        *,
        latent_dim: int,
        fc_dim: int,
        num_filters: int,
        prior_hidden_dim: int,
        min_var: float,
        prior_expert: bool,
        decoder_input_dim: int | None = None,
    ) -> None:
        super().__init__()
        self.view_shape = view_shape
        self.num_views = num_views
        self.prior_expert = prior_expert
        self.encoders = nn.ModuleList(
            ViewEncoder(view_shape, latent_dim, fc_dim, num_filters, min_var)
            for _ in range(num_views)
        )
        sizes = self.encoders[0].sizes
        self.decoders = nn.ModuleList(
            ViewDecoder(view_shape, sizes, decoder_input_dim or latent_dim, num_filters)
            for _ in range(num_views)
        )
        self.prior = LatentPrior(latent_dim, action_dim, prior_hidden_dim, min_var)

    def experts(self, views: torch.Tensor, encoders: nn.ModuleList | None = None) -> Gaussian:
        """Each view through its own encoder: (N, V, C, s, s) -> Gaussian (N, V, D).
        `encoders`: another set of V encoders (a target copy); default the model's own."""
        assert views.shape[1:] == (self.num_views, *self.view_shape), (
            f"views: expected (N, {self.num_views}, {', '.join(map(str, self.view_shape))}), "
            f"got {tuple(views.shape)}"
        )
        encoders = self.encoders if encoders is None else encoders
        per_view = [enc(views[:, v]) for v, enc in enumerate(encoders)]
        return Gaussian(
            torch.stack([g.mean for g in per_view], 1), torch.stack([g.var for g in per_view], 1)
        )

    def posterior(self, views: torch.Tensor, encoders: nn.ModuleList | None = None) -> Gaussian:
        """The joint posterior of z given all V views (Figure 3): Gaussian (N, D)."""
        return self.fuse(self.experts(views, encoders))

    def fuse(self, experts: Gaussian) -> Gaussian:
        """The V view experts (N, V, D) fused into the joint posterior (N, D)."""
        if self.prior_expert:  # MVAE's convention: N(0, I) joins the product as one more expert
            unit = standard_normal_like(experts.mean[:, :1])
            experts = Gaussian(
                torch.cat([experts.mean, unit.mean], 1), torch.cat([experts.var, unit.var], 1)
            )
        return product_of_experts(experts, dim=1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Every view's likelihood mean from the decoders' input: (N, input_dim) ->
        (N, V, C, s, s)."""
        return torch.stack([dec(z) for dec in self.decoders], 1)


# -- the loss terms of Eq. 8, each summed over views and steps as written and averaged over
# the batch. Shapes: B sequences, T steps, D latent dimensions.


def rec_loss(post_prev: Gaussian, num_views: int) -> torch.Tensor:
    """L_REC (Eq. 9), through its tractable bound (docs/smuco.md).

    -H(O_t^v | Z_{t-1}, A_{t-1}) <= I(O_{t-1}; Z_{t-1}) - H(O_t^v | A_{t-1})
                                 <= KL(q(z_{t-1} | o_{t-1}) || N(0, I)) + const,
    the same bound for every view v: V * sum_t KL of the joint posteriors of steps
    0..T-1 to the standard normal. `post_prev`: Gaussian (B, T, D).
    """
    assert post_prev.mean.ndim == 3, (
        f"post_prev: expected (B, T, D), got {tuple(post_prev.mean.shape)}"
    )
    kl = kl_normal(post_prev, standard_normal_like(post_prev.mean))  # (B, T)
    return num_views * kl.sum(1).mean()


def ll_loss(
    recon: torch.Tensor, target: torch.Tensor, std: float | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """L_LL (Eq. 10): -sum_v sum_t ln q_psi^v(o_t^v | z_t), z_t from the joint posterior.

    q_psi^v is a Gaussian with mean recon[:, :, v] and one standard deviation sigma_v for all
    its pixels: `std` when given, else the maximum-likelihood value for this batch,
    sigma_v^2 = the view's mean squared error (a calibrated decoder, Rybkin et al., 2021;
    docs/smuco.md). The constant 0.5 ln(2 pi) per pixel is left out. recon, target:
    (B, T, V, C, s, s) on the scale x/255 - 0.5. Returns the loss and sigma (V,), detached.
    """
    assert recon.shape == target.shape and recon.ndim == 6, (
        f"recon, target: expected equal (B, T, V, C, s, s), got {tuple(recon.shape)} and "
        f"{tuple(target.shape)}"
    )
    pixels = recon[0, :, 0].numel()  # T * C * s * s per sequence and view
    # A fused squared error: the images are the largest tensors of the update.
    sq = F.mse_loss(recon, target, reduction="none").sum((0, 1, 3, 4, 5)) / recon.shape[0]
    if std is None:
        var = (sq / pixels).clamp_min(MIN_DECODER_VAR)
    else:
        var = torch.full_like(sq, std**2)
    nll = 0.5 * sq / var + 0.5 * pixels * var.log()
    return nll.sum(), var.sqrt().detach()


def tc_loss(post: Gaussian, prior: Gaussian) -> torch.Tensor:
    """L_TC (Eq. 11): sum_t KL(q(z_t | o_t) || r_phi(z_t | z_{t-1}, a_{t-1})).

    The double sum over s and t reduces to its diagonal s = t for an encoder that reads
    one step's views (docs/smuco.md). post, prior: Gaussian (B, T, D) for steps 1..T.
    """
    assert post.mean.shape == prior.mean.shape and post.mean.ndim == 3, (
        f"post, prior: expected equal (B, T, D), got {tuple(post.mean.shape)} and "
        f"{tuple(prior.mean.shape)}"
    )
    return kl_normal(post, prior).sum(1).mean()


def cross_view_loss(post: Gaussian, experts: Gaussian) -> torch.Tensor:
    """MVTCAE's cross-view term (Hwang et al., 2021), unweighted:
    sum_t 1/V sum_v KL(q(z_t | o_t^{1:V}) || q^v(z_t | o_t^v)), the joint posterior against
    each view's own expert. It pulls every expert toward the joint posterior, so that no
    view's expert holds what the others' do not (a crop offset); with a product of experts
    it stays above zero even for views that agree, the joint being sharper than each.
    post: Gaussian (B, T, D); experts: Gaussian (B, T, V, D)."""
    assert experts.mean.shape[:2] + experts.mean.shape[3:] == post.mean.shape, (
        f"post, experts: expected (B, T, D) and (B, T, V, D), got {tuple(post.mean.shape)} "
        f"and {tuple(experts.mean.shape)}"
    )
    joint = Gaussian(post.mean.unsqueeze(2), post.var.unsqueeze(2))
    return kl_normal(joint, experts).mean(2).sum(1).mean()
