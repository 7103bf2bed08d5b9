"""SMuCo's math and networks: product of experts, Gaussian KL, shapes, sequence views."""

import math

import numpy as np
import pytest
import torch

from algorithms.common.replay import Replay
from algorithms.smuco import SMuCoAgent
from algorithms.smuco.model import (
    Gaussian,
    SMuCoModel,
    ViewDecoder,
    ViewEncoder,
    cross_view_loss,
    kl_normal,
    ll_loss,
    product_of_experts,
    rec_loss,
    tc_loss,
)
from harness.config import resolve


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small tensors run faster on one thread, above all on a machine whose cores are busy."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def log_prob(g: Gaussian, x: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, var), summed over the last axis."""
    return -0.5 * ((x - g.mean) ** 2 / g.var + g.var.log() + math.log(2 * math.pi)).sum(-1)


def experts(means, variances) -> Gaussian:
    """Experts along dim 0 of a single 1-d latent, shaped (1, V, 1)."""
    return Gaussian(torch.tensor(means)[None, :, None], torch.tensor(variances)[None, :, None])


def test_product_of_two_gaussians_matches_closed_form():
    m1, v1, m2, v2 = 1.0, 2.0, -3.0, 0.5
    joint = product_of_experts(experts([m1, m2], [v1, v2]), dim=1)
    assert joint.var.item() == pytest.approx(v1 * v2 / (v1 + v2))
    assert joint.mean.item() == pytest.approx((m1 * v2 + m2 * v1) / (v1 + v2))


def test_product_of_three_gaussians_is_inverse_variance_weighted():
    joint = product_of_experts(experts([1.0, 2.0, 3.0], [1.0, 2.0, 4.0]), dim=1)
    precision = 1 + 1 / 2 + 1 / 4
    assert joint.var.item() == pytest.approx(1 / precision)
    assert joint.mean.item() == pytest.approx((1 / 1 + 2 / 2 + 3 / 4) / precision)


def test_product_of_gaussians_equals_normalised_density_product():
    """The product of the densities, renormalised on a grid, is the PoE Gaussian."""
    e = experts([0.5, -1.0, 2.0], [0.3, 1.5, 0.8])
    joint = product_of_experts(e, dim=1)
    x = torch.linspace(-6, 6, 20001, dtype=torch.float64)
    log_p = sum(
        log_prob(Gaussian(e.mean[0, v].double(), e.var[0, v].double()), x[:, None])
        for v in range(3)
    )
    p = torch.exp(log_p - log_p.max())
    p = p / p.sum()
    mean = (p * x).sum()
    var = (p * (x - mean) ** 2).sum()
    assert mean.item() == pytest.approx(joint.mean.item(), abs=1e-4)
    assert var.item() == pytest.approx(joint.var.item(), rel=1e-3)


def test_a_very_confident_view_dominates():
    joint = product_of_experts(experts([4.0, -2.0, 0.0], [1e-6, 1.0, 3.0]), dim=1)
    assert joint.mean.item() == pytest.approx(4.0, abs=1e-4)
    assert joint.var.item() == pytest.approx(1e-6, rel=1e-4)


def test_one_view_returns_that_views_posterior():
    torch.manual_seed(0)
    model = tiny_model(num_views=1)
    views = torch.rand(5, 1, 3, 16, 16) * 255
    e = model.experts(views)
    post = model.posterior(views)
    assert torch.allclose(post.mean, e.mean[:, 0]) and torch.allclose(post.var, e.var[:, 0])


def test_standard_normal_expert_joins_the_product():
    torch.manual_seed(0)
    model = tiny_model(num_views=1, prior_expert=True)
    views = torch.rand(5, 1, 3, 16, 16) * 255
    e = model.experts(views)
    post = model.posterior(views)
    assert torch.allclose(post.var, e.var[:, 0] / (1 + e.var[:, 0]))
    assert torch.allclose(post.mean, e.mean[:, 0] / (1 + e.var[:, 0]))


def test_gaussian_kl_matches_monte_carlo():
    torch.manual_seed(0)
    q = Gaussian(torch.tensor([0.3, -1.0, 2.0]), torch.tensor([0.5, 2.0, 0.1]))
    p = Gaussian(torch.tensor([0.0, 0.5, 1.5]), torch.tensor([1.0, 0.7, 0.3]))
    x = q.mean + q.var.sqrt() * torch.randn(400_000, 3)
    mc = (log_prob(q, x) - log_prob(p, x)).mean()
    assert kl_normal(q, p).item() == pytest.approx(mc.item(), rel=0.01)
    assert kl_normal(q, q).item() == pytest.approx(0.0, abs=1e-6)
    # One dimension against the textbook formula.
    mq, vq, mp, vp = 0.3, 0.5, 0.0, 1.0
    expect = 0.5 * (math.log(vp / vq) + (vq + (mq - mp) ** 2) / vp - 1)
    assert kl_normal(q[:1], p[:1]).item() == pytest.approx(expect, rel=1e-6)


def test_cross_view_term_on_a_hand_built_case():
    """Two 1-d experts N(0, 1) and N(1, 1): the joint is N(0.5, 0.5), and the KL to either
    expert is 0.5 (ln 2 + 0.75 - 1); their mean, per step, summed over 3 steps."""
    view = experts([0.0, 1.0], [1.0, 1.0])  # (1, V, 1)
    joint = product_of_experts(view, dim=1)  # (1, 1)
    b, t = 2, 3
    post = Gaussian(joint.mean.expand(b, t, 1), joint.var.expand(b, t, 1))
    per_view = Gaussian(view.mean.expand(b, t, 2, 1), view.var.expand(b, t, 2, 1))
    one = 0.5 * (math.log(2.0) + 0.75 - 1.0)
    assert cross_view_loss(post, per_view).item() == pytest.approx(t * one, rel=1e-6)
    # Views that agree still leave the joint sharper than each: V identical N(0, 1) experts.
    same = Gaussian(torch.zeros(b, t, 4, 1), torch.ones(b, t, 4, 1))
    fused = product_of_experts(same, dim=2)
    expect = t * 0.5 * (math.log(4.0) + 0.25 - 1.0)
    assert cross_view_loss(fused, same).item() == pytest.approx(expect, rel=1e-6)


def test_loss_terms_on_hand_built_cases():
    unit = Gaussian(torch.zeros(2, 3, 4), torch.ones(2, 3, 4))
    assert rec_loss(unit, num_views=5).item() == 0.0
    shifted = Gaussian(torch.ones(2, 3, 4), torch.ones(2, 3, 4))
    # KL(N(1, 1) || N(0, 1)) = 0.5 per dimension: 4 dims, 3 steps, times V = 5.
    assert rec_loss(shifted, num_views=5).item() == pytest.approx(5 * 3 * 4 * 0.5)
    assert tc_loss(shifted, unit).item() == pytest.approx(3 * 4 * 0.5)
    recon, target = torch.zeros(2, 3, 2, 3, 4, 4), torch.full((2, 3, 2, 3, 4, 4), 0.5)
    pixels = 3 * 2 * 3 * 16  # steps x views x channels x pixels, per sequence
    loss, sigma = ll_loss(recon, target, std=1.0)
    assert loss.item() == pytest.approx(0.5 * 0.25 * pixels) and sigma.tolist() == [1.0, 1.0]
    # A sharper likelihood: 0.5 (e / std)^2 + ln std per pixel.
    loss, _ = ll_loss(recon, target, std=0.1)
    assert loss.item() == pytest.approx((0.5 * 0.25 / 0.01 + math.log(0.1)) * pixels)
    # Fitted: sigma^2 is each view's mean squared error, here 0.25 and 0.01.
    target[:, :, 1] = 0.1
    loss, sigma = ll_loss(recon, target, std=None)
    assert sigma.tolist() == pytest.approx([0.5, 0.1])
    half = pixels / 2
    assert loss.item() == pytest.approx((0.5 + math.log(0.5)) * half + (0.5 + math.log(0.1)) * half)
    # The fitted sigma is the likelihood's maximum: any fixed sigma gives a larger loss.
    for std in (0.05, 0.2, 0.4):
        assert (
            ll_loss(recon[:, :, :1], target[:, :, :1], std=std)[0]
            > ll_loss(recon[:, :, :1], target[:, :, :1], std=None)[0]
        )


def tiny_model(num_views: int, prior_expert: bool = False, size: int = 16) -> SMuCoModel:
    return SMuCoModel(
        (3, size, size),
        num_views,
        2,
        latent_dim=6,
        fc_dim=32,
        num_filters=8,
        prior_hidden_dim=16,
        min_var=1e-4,
        prior_expert=prior_expert,
    )


@pytest.mark.parametrize("size", [16, 32, 37, 64, 84])
def test_decoder_restores_every_view_size(size):
    enc = ViewEncoder((9, size, size), latent_dim=64, fc_dim=64, num_filters=32, min_var=1e-4)
    dec = ViewDecoder((9, size, size), enc.sizes, input_dim=64, num_filters=32)
    out = enc(torch.rand(2, 9, size, size) * 255)
    assert out.mean.shape == out.var.shape == (2, 64) and (out.var > 0).all()
    assert dec(out.mean).shape == (2, 9, size, size)
    assert len(enc.sizes) == 4  # the input and three stride-2 convolutions


def test_paper_architecture_at_64_px():
    """Appendix A.2: 2048 features after the convolutions and from the decoder's first layer."""
    enc = ViewEncoder((9, 64, 64), latent_dim=64, fc_dim=2048, num_filters=32, min_var=1e-4)
    dec = ViewDecoder((9, 64, 64), enc.sizes, input_dim=64, num_filters=32)
    assert enc.sizes == [(64, 64), (32, 32), (16, 16), (8, 8)]
    assert enc.fc[1].in_features == 2048 and enc.fc[1].out_features == 2048
    assert dec.fc[0].out_features == 2048
    convs = [m for m in enc.convs if isinstance(m, torch.nn.Conv2d)]
    assert all(
        c.kernel_size == (3, 3) and c.stride == (2, 2) and c.padding == (1, 1) for c in convs
    )
    assert [d.out_channels for d in dec.deconvs] == [32, 32, 9]


@pytest.mark.parametrize("num_views,seq_len", [(1, 1), (3, 4), (20, 2), (2, 20)])
def test_shapes_through_encoder_fusion_prior_and_decoders(num_views, seq_len):
    torch.manual_seed(0)
    model = tiny_model(num_views)
    b = 2
    views = torch.rand(b, seq_len + 1, num_views, 3, 16, 16) * 255
    e = model.experts(views.flatten(0, 1))
    assert e.mean.shape == (b * (seq_len + 1), num_views, 6)
    post = model.posterior(views.flatten(0, 1))
    assert post.mean.shape == post.var.shape == (b * (seq_len + 1), 6)
    z = post.rsample().unflatten(0, (b, seq_len + 1))
    prior = model.prior(z[:, :-1], torch.zeros(b, seq_len, 2))
    assert prior.mean.shape == prior.var.shape == (b, seq_len, 6)
    recon = model.decode(z[:, 1:].flatten(0, 1))
    assert recon.shape == (b * seq_len, num_views, 3, 16, 16)
    with pytest.raises(AssertionError, match=rf"got \(2, {num_views + 1}, 3, 16, 16\)"):
        model.experts(torch.zeros(2, num_views + 1, 3, 16, 16))


def coded_replay(episodes: int, steps: int, size: int = 12) -> Replay:
    """Frames whose every pixel holds 100 * episode + step (and x + y in channel 1)."""
    replay = Replay(10_000, 1, steps, 1, seed=0)
    grid = (torch.arange(size)[:, None] + torch.arange(size)[None, :]).numpy().astype(np.uint8)

    def frame(e, t):
        f = np.empty((1, 3, size, size), dtype=np.uint8)
        f[0, 0], f[0, 1], f[0, 2] = 100 * e + t, grid, 0
        return f

    for e in range(episodes):
        replay.start_episode(frame(e, 0))
        for t in range(steps):
            replay.add(np.full(1, t, np.float32), float(t), 1.0, frame(e, t + 1), t == steps - 1)
    return replay


def test_sequences_stay_inside_one_episode():
    replay = coded_replay(episodes=3, steps=6)
    batch = replay.sample_sequences(200, 4)
    code = batch["obs"][:, :, 0, 0, 0, 0].astype(int)  # (B, T+1)
    episode, step = code // 100, code % 100
    assert (episode == episode[:, :1]).all()
    assert (np.diff(step, axis=1) == 1).all()
    np.testing.assert_array_equal(batch["action"][:, :, 0], step[:, :-1])


@pytest.mark.parametrize("over_time", ["held", "fresh"])
def test_sequence_views_keep_time_order_and_hold_views(over_time):
    torch.manual_seed(0)
    cfg = resolve(
        "smuco",
        "dmc/cartpole-swingup",
        0,
        "debug",
        overrides={
            "render_size": "12",
            "view_size": "8",
            "frame_stack": "1",
            "num_views": "3",
            "views_over_time": over_time,
        },
    ).agent
    agent = SMuCoAgent(cfg, (1, 3, 12, 12), 1, torch.device("cpu"))
    batch = coded_replay(episodes=2, steps=6).sample_sequences(16, 4)
    obs = torch.as_tensor(batch["obs"])
    views = agent.sequence_views(obs)
    assert views.shape == (16, 5, 3, 3, 8, 8)
    # Channel 0 carries the step: each step's views come from that step's frame.
    step_code = views[:, :, :, 0].flatten(2)
    assert (step_code == obs[:, :, None, 0, 0, :1, :1].flatten(2).float()).all()
    # Channel 1 carries x + y: its top-left value is the crop offset's sum.
    offset = views[:, :, :, 1, 0, 0]  # (B, T+1, V)
    held = (offset == offset[:, :1]).all()
    assert held if over_time == "held" else not held
    assert not (offset == offset[:, :, :1]).all()  # the V views differ from each other
