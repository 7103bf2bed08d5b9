"""PI-SAC's CEB loss and FRN beside the authors' TensorFlow code, on the same inputs.

python benchmarks/pisac_reference_check.py --reference PATH [--batch 64] [--dim 50] [--seed 0]

PATH is a checkout of google-research/pisac (the port follows commit fdebf61); nothing of it
is copied here. This needs TensorFlow, TensorFlow Probability, gin-config and pstar in the
interpreter that runs it (a separate virtual environment is fine: the script imports this
project's `algorithms.pisac` from the repository, which needs torch and numpy only).
`ceb_task.py` imports `tf_agents.utils.eager_utils` for gradient clipping, which `CEB.loss`
does not use; without tf-agents installed the script provides an empty module of that name
and says so.

It compares, on random inputs of the shapes a PI-SAC update uses ([B, 1, Z] in the
reference, T = 1):
  - `ceb_task.CEB(...).loss(z, e, b0, b1)` (beta 0.01, smoothing 0.6, `smooth_mode='b'`, pure
    contrastive) with `algorithms.pisac.ceb_loss`, and the gradients of each with respect to
    z and the three means;
  - `encoders.FRN` (when tf-agents imports, as `encoders.py` needs it) with `algorithms.pisac.FRN`
    on the same activations and parameters (NHWC there, NCHW here).
It prints the largest relative difference of each and exits 0 when all are below --tol.
"""

from __future__ import annotations

import argparse
import os
import sys
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def import_reference(path: Path):
    # The reference is written for Keras 2: TensorFlow's tf-keras package, where installed.
    os.environ.setdefault("TF_USE_LEGACY_KERAS", "1")
    sys.path.insert(0, str(path))
    shimmed = False
    try:
        import tf_agents.utils.eager_utils  # noqa: F401
    except ImportError:
        pkg = types.ModuleType("tf_agents")
        utils = types.ModuleType("tf_agents.utils")
        eager = types.ModuleType("tf_agents.utils.eager_utils")
        pkg.utils, utils.eager_utils = utils, eager
        sys.modules.update(
            {"tf_agents": pkg, "tf_agents.utils": utils, "tf_agents.utils.eager_utils": eager}
        )
        shimmed = True
    from pisac import ceb_task

    encoders = None
    if not shimmed:
        from pisac import encoders
    return ceb_task, encoders, shimmed


def compare_networks(encoders, pisac, tf, torch, rng) -> list[tuple[str, float]]:
    """`encoders.FRNConv` and `encoders.MVNormalDiagParamHead` against the port's networks
    with the reference's weights copied in (Keras kernels are HWIO and flatten NHWC; torch's
    are OIHW and flatten NCHW), on the same batch."""
    size, channels, batch, actions = 48, 9, 16, 3
    cfg = pisac.PISACConfig(render_size=size, num_layers=2)
    # A float spec: tf-agents cannot sample a uint8 one to build the variables; the images are
    # divided by 255 here as FRNConv does for uint8 input.
    spec = tf.TensorSpec((size, size, channels), tf.float32)
    ref_enc = encoders.FRNConv(
        spec, filters=(32, 32), strides=(2, 1), kernels=(3, 3), output_dim=50
    )
    ref_enc.create_variables()
    ours = pisac.FRNEncoder((channels, size, size), cfg.num_layers, cfg.num_filters, 50)
    ref_layers = ref_enc._encoder.layers  # conv, FRN, conv, FRN, flatten, dense, layernorm
    convs = [m for m in ours.convs if isinstance(m, torch.nn.Conv2d)]
    frns = [m for m in ours.convs if isinstance(m, pisac.FRN)]
    with torch.no_grad():
        for conv, frn, (ref_conv, ref_frn) in zip(
            convs, frns, zip(ref_layers[0:4:2], ref_layers[1:4:2])
        ):
            kernel, bias = (v.numpy() for v in ref_conv.weights)
            conv.weight.copy_(torch.tensor(kernel.transpose(3, 2, 0, 1)))
            conv.bias.copy_(torch.tensor(bias))
            for name in ("gamma", "beta", "tau"):
                value = rng.normal(size=(1, 1, 1, 32)).astype(np.float32)  # off their init
                getattr(ref_frn, name).assign(value)
                getattr(frn, name).copy_(torch.tensor(value.transpose(0, 3, 1, 2)))
        dense, norm = ref_layers[5], ref_layers[6]
        kernel, bias = (v.numpy() for v in dense.weights)
        h = w = (size - 3) // 2 + 1 - 2  # two valid 3x3 convs, the first of stride 2
        kernel = kernel.reshape(h, w, 32, 50).transpose(2, 0, 1, 3).reshape(-1, 50)
        ours.fc.weight.copy_(torch.tensor(kernel.T))
        ours.fc.bias.copy_(torch.tensor(bias))
        gamma, beta = (v.numpy() for v in norm.weights[:2])
        ours.norm.weight.copy_(torch.tensor(gamma))
        ours.norm.bias.copy_(torch.tensor(beta))
    images = rng.integers(0, 256, (batch, size, size, channels), dtype=np.uint8)
    ref_feat, _ = ref_enc(tf.constant(images.astype(np.float32) / 255.0))
    feat = ours(torch.tensor(images.transpose(0, 3, 1, 2)))
    rows = [("FRNConv features, same weights", rel(feat.detach().numpy(), ref_feat.numpy()))]

    head_in = [tf.TensorSpec((50,), tf.float32), tf.TensorSpec((actions,), tf.float32)]
    ref_head = encoders.MVNormalDiagParamHead(head_in, output_dim=50)
    ref_head.create_variables()
    head = pisac.GaussianHead(50 + actions, 128, 50)
    dense_layers = [m for m in ref_head._fc_encoder.layers if hasattr(m, "kernel")]
    linears = [m for m in head.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin, ref in zip(linears, dense_layers, strict=True):
            kernel, bias = ref.kernel.numpy(), ref.bias.numpy()
            lin.weight.copy_(torch.tensor(kernel[:, : lin.out_features].T))  # the mean half
            lin.bias.copy_(torch.tensor(bias[: lin.out_features]))
    a = rng.uniform(-1, 1, (batch, actions)).astype(np.float32)
    x = rng.normal(size=(batch, 50)).astype(np.float32)
    (ref_loc, _), _ = ref_head([tf.constant(x), tf.constant(a)], training=True)
    loc = head(torch.tensor(x), torch.tensor(a))
    rows.append(("CEB head mean (BatchNorm, training)", rel(loc.detach().numpy(), ref_loc.numpy())))
    return rows


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", type=Path, required=True, help="a google-research/pisac checkout")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--dim", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-5)
    args = p.parse_args()
    if not (args.reference / "pisac" / "ceb_task.py").exists():
        print(
            f"--reference {args.reference}: no pisac/ceb_task.py there (a google-research/pisac checkout?)"
        )
        return 2

    ceb_task, encoders, shimmed = import_reference(args.reference.resolve())
    import tensorflow as tf
    import tensorflow_probability as tfp
    import torch

    sys.path.insert(0, str(ROOT))
    from algorithms import pisac

    if shimmed:
        print(
            "tf-agents not installed: ceb_task imported with an empty tf_agents.utils.eager_utils"
        )
    rng = np.random.default_rng(args.seed)
    b, d = args.batch, args.dim
    mu_e, mu_b0, mu_b1 = (rng.normal(size=(b, d)).astype(np.float32) for _ in range(3))
    z = (mu_e + rng.normal(size=(b, d))).astype(np.float32)
    beta, smoothing = 0.01, 0.6

    # The reference, on [B, T=1, Z] as `model_train_step` calls it.
    tf_in = [tf.Variable(a[:, None, :]) for a in (z, mu_e, mu_b0, mu_b1)]
    mvn = tfp.distributions.MultivariateNormalDiag
    ceb = ceb_task.CEB(
        beta_fn=lambda: beta,
        forward_smoothing_weight=smoothing,
        smooth_mode="b",
        step_counter=tf.Variable(0, dtype=tf.int64),
    )
    with tf.GradientTape() as tape:
        ones = tf.ones_like(tf_in[1])
        ref_loss = ceb.loss(tf_in[0], mvn(tf_in[1], ones), mvn(tf_in[2], ones), mvn(tf_in[3], ones))
    ref_grads = [g.numpy()[:, 0] for g in tape.gradient(ref_loss, tf_in)]

    ours_in = [torch.tensor(a, requires_grad=True) for a in (z, mu_e, mu_b0, mu_b1)]
    loss, _ = pisac.ceb_loss(*ours_in, beta, smoothing)
    loss.backward()
    rows = [("CEB loss", rel(loss.item(), float(ref_loss.numpy())))]
    for name, t, g in zip(("z", "mu_e", "mu_b(y)", "mu_b(y')"), ours_in, ref_grads, strict=True):
        rows.append((f"d loss / d {name}", rel(t.grad.numpy(), g)))

    if encoders is not None:
        x = rng.normal(size=(4, 7, 9, 5)).astype(np.float32)  # NHWC
        frn_ref = encoders.FRN()
        frn_ref(tf.constant(x))  # built by a first call, then given the parameters below
        params = {
            k: rng.normal(size=(1, 1, 1, 5)).astype(np.float32) for k in ("gamma", "beta", "tau")
        }
        for k, v in params.items():
            getattr(frn_ref, k).assign(v)
        frn = pisac.FRN(5)
        with torch.no_grad():
            for k, v in params.items():
                getattr(frn, k).copy_(torch.tensor(v.transpose(0, 3, 1, 2)))
        ours = frn(torch.tensor(x.transpose(0, 3, 1, 2))).detach().numpy().transpose(0, 2, 3, 1)
        rows.append(("FRN output", rel(ours, frn_ref(tf.constant(x)).numpy())))
        rows += compare_networks(encoders, pisac, tf, torch, rng)
    else:
        print("FRN and the networks not compared: encoders.py needs tf-agents")

    print(f"reference: {args.reference} (TensorFlow {tf.__version__}, TFP {tfp.__version__})")
    print(f"batch {b}, z dim {d}, beta {beta}, smoothing {smoothing}, float32")
    print("| quantity | largest relative difference |")
    print("|---|---:|")
    for name, value in rows:
        print(f"| {name} | {value:.2e} |")
    worst = max(v for _, v in rows)
    print("all within tolerance" if worst <= args.tol else f"over tolerance {args.tol}")
    return 0 if worst <= args.tol else 1


if __name__ == "__main__":
    raise SystemExit(main())
