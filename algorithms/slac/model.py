"""SLAC's sequential latent variable model (Lee, Nagabandi, Abbeel and Levine, 2020,
"Stochastic Latent Actor-Critic", Section 5 and Appendix B).

A port of `ModelDistributionNetwork` in alexlee-gk/slac at 14a366e
(`slac/agents/slac/model_distribution_network.py`), read beside toshikwa/slac.pytorch at
8b9d520 (`slac/network/latent.py`). The latent is z = (z1, z2), z1 small and z2 large:

    p(z1_0) = N(0, I)                     q(z1_0 | x_0)
    p(z2_0 | z1_0)                        q(z2_0 | z1_0) = p(z2_0 | z1_0)
    p(z1_t+1 | z2_t, a_t)                 q(z1_t+1 | x_t+1, z2_t, a_t)
    p(z2_t+1 | z1_t+1, z2_t, a_t)         q(z2_t+1 | z1_t+1, z2_t, a_t) = p(z2_t+1 | ...)
    p(x_t | z1_t, z2_t)                   p(r_t | z_t, a_t, z_t+1)

q(z2) shares p(z2)'s module, so only z1 has a KL term. The model is trained by the ELBO of
a window of T + 1 frames and T actions and rewards (SLAC's Eq. 7, the reference's
`compute_loss`):

    loss = -mean_B sum_t [ log p(x_t | z_t) + log p(r_t | z_t, a_t, z_t+1)
                           - KL(q(z1_t | .) || p(z1_t | .)) ]

with the KL analytic (`kl_analytic=True`), the image term summed over pixels and channels,
and posterior samples drawn one step after another (reparameterized).

Two differences from the TensorFlow code, both shared with the PyTorch port:
- padding: Keras' 'SAME' pads these even sizes one pixel more at the bottom and right
  than at the top and left; the layers here pad symmetrically (as the port's). Shapes and
  parameter counts are the same; receptive fields sit one pixel apart.
- episode starts: the reference resets the filter where a window crosses into a new
  episode (`step_types == FIRST`); the replay here only yields windows inside one
  episode, so no reset falls inside a window and the reward mask (TF: the step before a
  window's LAST step) is all ones. `loss` still takes a mask, for the port's transcription.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from algorithms.common.encoder import glorot_init

LEAK = 0.2  # tf.nn.leaky_relu's default slope, used by every model layer


class GaussianMLP(nn.Module):
    """`MultivariateNormalDiag`: two leaky-ReLU layers, then the mean and
    std = softplus(.) + 1e-5 of a diagonal Gaussian over `out_dim`."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim),
            nn.LeakyReLU(LEAK),
            nn.Linear(hidden_dim, hidden_dim),
            nn.LeakyReLU(LEAK),
            nn.Linear(hidden_dim, 2 * out_dim),
        )

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, std = self.net(torch.cat(inputs, dim=-1)).chunk(2, dim=-1)
        return mean, F.softplus(std) + 1e-5


class Compressor(nn.Module):
    """`Compressor`: images in [0, 1], (N, C, 64, 64) -> features (N, 8 * depth): convs of
    depth, 2, 4 and 8 x depth filters (5x5 then 3x3, stride 2), a 4x4 'VALID' conv of 8 x
    depth, leaky ReLU after each."""

    def __init__(self, in_channels: int, depth: int) -> None:
        super().__init__()
        d = depth
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, d, 5, 2, 2),
            nn.LeakyReLU(LEAK),
            nn.Conv2d(d, 2 * d, 3, 2, 1),
            nn.LeakyReLU(LEAK),
            nn.Conv2d(2 * d, 4 * d, 3, 2, 1),
            nn.LeakyReLU(LEAK),
            nn.Conv2d(4 * d, 8 * d, 3, 2, 1),
            nn.LeakyReLU(LEAK),
            nn.Conv2d(8 * d, 8 * d, 4),
            nn.LeakyReLU(LEAK),
            nn.Flatten(),
        )
        self.feature_dim = 8 * d

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(..., C, H, W) -> (..., feature_dim)."""
        lead = images.shape[:-3]
        return self.net(images.reshape(-1, *images.shape[-3:])).reshape(*lead, -1)


class Decoder(nn.Module):
    """`Decoder`: the compressor mirrored with transposed convs, leaky ReLU after each layer
    (the output layer's too, as the reference and the port): the mean of p(x | z)."""

    def __init__(self, latent_dim: int, out_channels: int, depth: int) -> None:
        super().__init__()
        d = depth
        self.net = nn.Sequential(
            nn.ConvTranspose2d(latent_dim, 8 * d, 4),
            nn.LeakyReLU(LEAK),
            nn.ConvTranspose2d(8 * d, 4 * d, 3, 2, 1, output_padding=1),
            nn.LeakyReLU(LEAK),
            nn.ConvTranspose2d(4 * d, 2 * d, 3, 2, 1, output_padding=1),
            nn.LeakyReLU(LEAK),
            nn.ConvTranspose2d(2 * d, d, 3, 2, 1, output_padding=1),
            nn.LeakyReLU(LEAK),
            nn.ConvTranspose2d(d, out_channels, 5, 2, 2, output_padding=1),
            nn.LeakyReLU(LEAK),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(..., latent_dim) -> (..., C, 64, 64)."""
        lead = z.shape[:-1]
        out = self.net(z.reshape(-1, z.shape[-1], 1, 1))
        return out.reshape(*lead, *out.shape[1:])


def gaussian_kl(
    mean_q: torch.Tensor, std_q: torch.Tensor, mean_p: torch.Tensor, std_p: torch.Tensor
) -> torch.Tensor:
    """KL(N(mean_q, std_q^2) || N(mean_p, std_p^2)) per dimension (no reduction)."""
    var_ratio = (std_q / std_p).pow(2)
    return 0.5 * (var_ratio + ((mean_q - mean_p) / std_p).pow(2) - 1.0 - var_ratio.log())


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, std^2) per element (no reduction)."""
    return -0.5 * ((x - mean) / std).pow(2) - std.log() - 0.5 * math.log(2.0 * math.pi)


@dataclass
class Posterior:
    """The filter's output on a window: (B, T + 1, .) each."""

    z1_mean: torch.Tensor
    z1_std: torch.Tensor
    z1: torch.Tensor
    z2: torch.Tensor

    @property
    def z(self) -> torch.Tensor:
        """z_t = (z1_t, z2_t), what the critic reads."""
        return torch.cat([self.z1, self.z2], dim=-1)


class LatentModel(nn.Module):
    def __init__(
        self,
        in_channels: int,
        action_dim: int,
        depth: int,
        z1_dim: int,
        z2_dim: int,
        hidden_dim: int,
        decoder_std: float,
    ) -> None:
        super().__init__()
        self.z1_dim, self.z2_dim = z1_dim, z2_dim
        self.decoder_std = decoder_std
        self.compressor = Compressor(in_channels, depth)
        f = self.compressor.feature_dim
        # p(z2_0 | z1_0), also q(z2_0 | z1_0)
        self.z2_first = GaussianMLP(z1_dim, hidden_dim, z2_dim)
        # p(z1_t+1 | z2_t, a_t)
        self.z1_prior = GaussianMLP(z2_dim + action_dim, hidden_dim, z1_dim)
        # p(z2_t+1 | z1_t+1, z2_t, a_t), also q(z2_t+1 | z1_t+1, z2_t, a_t)
        self.z2_next = GaussianMLP(z1_dim + z2_dim + action_dim, hidden_dim, z2_dim)
        # q(z1_0 | x_0)
        self.z1_first_posterior = GaussianMLP(f, hidden_dim, z1_dim)
        # q(z1_t+1 | x_t+1, z2_t, a_t)
        self.z1_posterior = GaussianMLP(f + z2_dim + action_dim, hidden_dim, z1_dim)
        # p(r_t | z_t, a_t, z_t+1), its std learned (`reward_stddev=None`)
        self.reward = GaussianMLP(2 * (z1_dim + z2_dim) + action_dim, hidden_dim, 1)
        self.decoder = Decoder(z1_dim + z2_dim, in_channels, depth)
        self.apply(glorot_init)

    def posterior(
        self, features: torch.Tensor, actions: torch.Tensor, sample: bool = True
    ) -> Posterior:
        """Filters a window: features (B, T + 1, F) of x_0..x_T, actions (B, T, A) of
        a_0..a_T-1. Samples are drawn in the order z1_0, z2_0, z1_1, z2_1, ... (the port's),
        each reparameterized; `sample=False` runs the filter on its means instead (for
        read-outs)."""

        def draw(mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
            return mean + std * torch.randn_like(std) if sample else mean

        z1_mean, z1_std = self.z1_first_posterior(features[:, 0])
        z1 = draw(z1_mean, z1_std)
        z2 = draw(*self.z2_first(z1))
        means, stds, z1s, z2s = [z1_mean], [z1_std], [z1], [z2]
        for t in range(1, features.shape[1]):
            a = actions[:, t - 1]
            z1_mean, z1_std = self.z1_posterior(features[:, t], z2, a)
            z1 = draw(z1_mean, z1_std)
            z2 = draw(*self.z2_next(z1, z2, a))
            means.append(z1_mean)
            stds.append(z1_std)
            z1s.append(z1)
            z2s.append(z2)
        stack = lambda xs: torch.stack(xs, dim=1)  # noqa: E731
        return Posterior(stack(means), stack(stds), stack(z1s), stack(z2s))

    def z1_prior_of(
        self, post: Posterior, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """p(z1_t | .) for t = 0..T: N(0, I) at t = 0, then p(z1_t | z2_t-1, a_t-1) on the
        posterior's samples."""
        mean, std = self.z1_prior(post.z2[:, :-1], actions)
        first_mean = torch.zeros_like(mean[:, :1])
        return (
            torch.cat([first_mean, mean], dim=1),
            torch.cat([torch.ones_like(first_mean), std], dim=1),
        )

    def loss(
        self,
        images: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        features: torch.Tensor | None = None,
        post: Posterior | None = None,
        reward_mask: torch.Tensor | None = None,
        kl_weight: float = 1.0,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The negative ELBO of windows: images (B, T + 1, C, H, W) in [0, 1], actions
        (B, T, A), rewards (B, T). `features` and `post` may be passed when the caller has
        computed them (with gradient) on these images; `reward_mask` (B, T) weighs the
        reward terms (ones if None); `kl_weight` scales the KL in the loss (1: Eq. 7; the
        terms report it unscaled). Returns the loss and its terms, each summed over time
        and averaged over the batch."""
        if features is None:
            features = self.compressor(images)
        if post is None:
            post = self.posterior(features, actions)
        prior_mean, prior_std = self.z1_prior_of(post, actions)
        kl = gaussian_kl(post.z1_mean, post.z1_std, prior_mean, prior_std).sum((1, 2)).mean()
        z = post.z
        image_mean = self.decoder(z)
        std = torch.full_like(image_mean, self.decoder_std)
        image_ll = gaussian_log_prob(images, image_mean, std).sum((1, 2, 3, 4)).mean()
        r_mean, r_std = self.reward(z[:, :-1], actions, z[:, 1:])
        reward_ll = gaussian_log_prob(rewards, r_mean.squeeze(-1), r_std.squeeze(-1))
        if reward_mask is not None:
            reward_ll = reward_ll * reward_mask
        reward_ll = reward_ll.sum(1).mean()
        loss = kl_weight * kl - image_ll - reward_ll
        with torch.no_grad():
            pixels = images[0, 0].numel()
            mse = (images - image_mean).pow(2).sum((2, 3, 4)).mean() / pixels
        return loss, {
            "model_loss": loss,
            "kl": kl,
            "image_log_likelihood": image_ll,
            "reward_log_likelihood": reward_ll,
            "image_mse": mse,
        }
