"""PyTorch eager peer of the two train steps (``experiments.bench.train --peer torch``).

The issue that asked for it (issue 20) measured the ``small`` model written in plain PyTorch
eager faster than the jitted JAX steps; this module keeps that peer in the project so the
comparison can be rerun and stays fair:

- :class:`~experiments.bench.torch_peer_model.TorchDepthModel` is the network;
  :func:`load_jax_params` copies a JAX train state's parameters into it (HWIO → OIHW
  convolution kernels, Dense [in, out] → Linear [out, in], LayerNorm scale → weight), and
  :func:`jax_layout_gradients` returns its gradients in the JAX layout and paths.
- :class:`TorchPeer` runs the same two steps as ``ed_jax.train.steps``: the text step
  (silog + text_kl_weight · KL of the text VAE; trains ``text`` + ``decoder``) and the image
  step (silog + eps_kl_weight · batch KL of eps~, text VAE frozen; trains ``image`` +
  ``decoder``), one global-norm clip over the trained groups, one fused ``torch.optim.Adam``
  per group (the JAX step's Adam: moments and counts move only for the trained groups, every
  parameter of a trained group counts a step even with a zero gradient), and the learning
  rate from the global step. The text step's eps ~ N(0, I) can be passed in (the JAX step's
  own draw, see :func:`jax_text_step_noise`), so gradients compare exactly.

torch (the ``parity`` extra: ``pip install torch==2.13.0``) is imported here and in
``torch_peer_model`` only; ``experiments.bench.train`` imports this module only for
``--peer torch``.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import torch

from ed_jax.errors import InputError
from ed_jax.models.config import ModelConfig
from ed_jax.models.depth_model import text_branch_reads
from ed_jax.train.losses import LossConfig
from ed_jax.train.train_state import GROUPS, STEP_GROUPS, OptimizerConfig
from experiments.bench.torch_peer_model import TorchDepthModel

#: Top-level torch submodule → optimiser group (``ed_jax.models.depth_model.PARAMETER_GROUPS``).
_MODULE_GROUPS = {
    "text_vae": "text",
    "rgb_encoder": "image",
    "depth_encoder": "image",
    "fusion": "image",
    "sampler": "image",
    "decoder": "decoder",
}


# ------------------------------------------------------------------ parameter layouts


def _path_name(path) -> str:
    """jax key path of a State leaf → "decoder/stages/0/..." (Variable ``value`` keys dropped)."""
    parts = []
    for key in path:
        name = getattr(key, "key", getattr(key, "name", getattr(key, "idx", key)))
        if name == "value" and type(key).__name__ == "GetAttrKey":
            continue
        parts.append(str(name))
    return "/".join(parts)


def flat_jax_params(params) -> dict[str, np.ndarray]:
    """{group: nnx.State} (``TrainState.params``) or one State → {"a/b/kernel": array}."""
    import jax

    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    flat = {_path_name(path): np.asarray(leaf) for path, leaf in leaves}
    # TrainState.params is keyed by group first; the model's paths start one level lower.
    if all(name.split("/")[0] in GROUPS for name in flat):
        flat = {name.split("/", 1)[1]: value for name, value in flat.items()}
    return flat


def _torch_name(jax_name: str) -> str:
    """JAX path → torch parameter name (the modules mirror the JAX submodule names)."""
    parts = jax_name.split("/")
    last = parts[-1]
    prefix = parts[:-1]
    if last == "kernel" and prefix[-1] in ("qkv_dwconv", "dwconv"):
        prefix = [*prefix, "conv"]  # the depthwise conv is wrapped once more in torch
    leaf = {"kernel": "weight", "scale": "weight"}.get(last, last)
    return ".".join([*prefix, leaf])


def to_torch_layout(value: np.ndarray) -> np.ndarray:
    """JAX array → torch layout: HWIO → OIHW (depthwise [3, 3, 1, C] → [C, 1, 3, 3]),
    Dense [in, out] → Linear [out, in]; other shapes unchanged."""
    if value.ndim == 4:
        return np.ascontiguousarray(value.transpose(3, 2, 0, 1))
    if value.ndim == 2:
        return np.ascontiguousarray(value.T)
    return value


def to_jax_layout(value: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_torch_layout`."""
    if value.ndim == 4:
        return np.ascontiguousarray(value.transpose(2, 3, 1, 0))
    if value.ndim == 2:
        return np.ascontiguousarray(value.T)
    return value


def load_jax_params(module: TorchDepthModel, params) -> None:
    """Copy JAX parameters into ``module`` in place.

    Args:
        module: the torch model built from the same ``ModelConfig``.
        params: ``TrainState.params`` ({group: nnx.State}), an ``nnx.State`` of the model,
            or a flat {"decoder/...": array} dict.

    Raises InputError naming the first parameter missing on either side or of another shape.
    """
    flat = (
        params
        if isinstance(params, dict) and all(isinstance(v, np.ndarray) for v in params.values())
        else flat_jax_params(params)
    )
    torch_params = dict(module.named_parameters())
    mapped = {_torch_name(name): name for name in flat}
    missing = sorted(set(torch_params) - set(mapped))
    extra = sorted(set(mapped) - set(torch_params))
    if missing or extra:
        raise InputError(
            f"params must match the torch peer's parameters: torch-only {missing[:3]}, "
            f"jax-only {[mapped[e] for e in extra[:3]]}"
        )
    with torch.no_grad():
        for torch_name, jax_name in mapped.items():
            # A writable copy: arrays fetched from JAX are read-only views.
            value = np.array(to_torch_layout(np.asarray(flat[jax_name], np.float32)))
            target = torch_params[torch_name]
            if tuple(value.shape) != tuple(target.shape):
                raise InputError(
                    f"params[{jax_name!r}] has shape {value.shape} in torch layout, the peer "
                    f"needs {tuple(target.shape)}"
                )
            target.copy_(torch.from_numpy(value))


def jax_layout_params(module: TorchDepthModel) -> dict[str, np.ndarray]:
    """The module's parameters as {JAX path: array in JAX layout}."""
    return {
        _jax_name(name): to_jax_layout(p.detach().numpy().copy())
        for name, p in module.named_parameters()
    }


def jax_layout_gradients(module: TorchDepthModel) -> dict[str, np.ndarray]:
    """The module's ``.grad``s as {JAX path: array in JAX layout} (zeros where None)."""
    return {
        _jax_name(name): to_jax_layout(
            (p.grad if p.grad is not None else torch.zeros_like(p)).detach().numpy().copy()
        )
        for name, p in module.named_parameters()
    }


def _jax_name(torch_name: str) -> str:
    parts = torch_name.split(".")
    if parts[-2] == "conv" and parts[-3] in ("qkv_dwconv", "dwconv"):
        parts = [*parts[:-2], parts[-1]]
    is_norm = parts[-2].startswith("norm")
    leaf = {"weight": "scale" if is_norm else "kernel"}.get(parts[-1], parts[-1])
    return "/".join([*parts[:-1], leaf])


def group_parameters(module: TorchDepthModel) -> dict[str, list[torch.nn.Parameter]]:
    """{group: parameters} with the JAX optimiser groups ("text", "image", "decoder")."""
    groups = {g: [] for g in GROUPS}
    for name, p in module.named_parameters():
        groups[_MODULE_GROUPS[name.split(".")[0]]].append(p)
    return groups


def parameter_counts(module: TorchDepthModel) -> dict[str, int]:
    """Scalars per group, as ``ed_jax.train.train_state.parameter_counts``."""
    return {g: sum(p.numel() for p in ps) for g, ps in group_parameters(module).items()}


# ------------------------------------------------------------------ losses


def silog_loss(pred, gt, loss_config: LossConfig):
    """``ed_jax.train.losses.silog_loss`` in torch (both forms), [B, H, W] → scalar."""
    valid = (gt > loss_config.min_depth) & (gt < loss_config.max_depth)
    one = torch.ones_like(pred)
    diff = torch.log(torch.where(valid, pred, one)) - torch.log(torch.where(valid, gt, one))
    if loss_config.silog_form == "wordepth":
        diff = torch.where(diff.abs() > 1e-3, diff, torch.zeros_like(diff))
        lam = loss_config.variance_focus
    else:
        lam = 1.0
    diff = torch.where(valid, diff, torch.zeros_like(diff)).flatten(1)  # [B, H·W]
    num = valid.flatten(1).sum(dim=-1).to(diff.dtype) + 1e-6
    per_image = (diff**2).sum(dim=-1) / num - lam * (diff.sum(dim=-1) / num) ** 2
    return torch.sum(per_image * num / diff.shape[1])


def text_kl_loss(mu, log_var):
    """Mean over the batch of KL(N(mu, exp(log_var)) ‖ N(0, I)) summed over the latent."""
    return torch.mean(-0.5 * torch.sum(1.0 + log_var - mu**2 - torch.exp(log_var), dim=-1))


def eps_batch_kl_loss(eps):
    """KL of eps~'s per-channel batch statistics against N(0, 1); eps [B, d, h, w]."""
    mean = eps.mean(dim=(0, 2, 3))
    var = eps.var(dim=(0, 2, 3), correction=1)
    return torch.sum(-0.5 * (1.0 + torch.log(var + 1e-12) - mean**2 - var))


# ------------------------------------------------------------------ the steps


def jax_text_step_noise(state, config: ModelConfig, batch_size: int) -> np.ndarray:
    """The eps [B, h, w, d] the JAX text step draws from ``state`` (fold_in(key, step))."""
    import jax

    h, w = config.latent_grid
    key = jax.random.fold_in(state.key, state.step)
    return np.asarray(jax.random.normal(key, (batch_size, h, w, config.latent_dim)))


def _as_tensor(x) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.from_numpy(np.array(x))  # writable copy


class TorchPeer:
    """The two train steps of ``ed_jax.train.steps`` in PyTorch eager.

    Args:
        config: the model configuration (Table 6 row 5, e.g. ``model_config("small")``).
        params: JAX parameters to start from (see :func:`load_jax_params`).
        optimizer_config: Adam b1, b2, eps, the global-norm clip and
            ``freeze_unread_on_text_steps`` (weight decay is not ported: InputError if set).
        loss_config: loss form and weights.
        learning_rate: global step (int) → learning rate (float), e.g. the JAX schedule.
        step: global step to start from (the JAX ``TrainState.step``).

    Batches are dicts of NHWC arrays as the JAX steps take them: ``image`` [B, H, W, 3] uint8
    (or float in [0, 1]), ``depth`` and ``embodied_depth`` [B, H, W] metres,
    ``text_feature`` [B, F]; numpy arrays or torch tensors.
    """

    def __init__(
        self,
        config: ModelConfig,
        params,
        *,
        optimizer_config: OptimizerConfig,
        loss_config: LossConfig,
        learning_rate: Callable[[int], float],
        step: int = 0,
    ):
        if optimizer_config.weight_decay:
            raise InputError(
                f"optimizer_config must have weight_decay=0 for the torch peer, got "
                f"{optimizer_config!r}"
            )
        self.config = config
        self.loss_config = loss_config
        self.learning_rate = learning_rate
        self.max_grad_norm = float(optimizer_config.max_grad_norm)
        self.step = int(step)
        self.model = TorchDepthModel(config)
        load_jax_params(self.model, params)
        self.groups = group_parameters(self.model)
        betas = (optimizer_config.b1, optimizer_config.b2)
        # The rate is set per step from the global step; fused: one kernel per group update.
        self.optimizers = {
            g: torch.optim.Adam(ps, lr=0.0, betas=betas, eps=optimizer_config.eps, fused=True)
            for g, ps in self.groups.items()
        }
        # Decoder parameters a text step leaves as they are (``freeze_unread_on_text_steps``).
        self.unread_on_text_steps = set()
        if optimizer_config.freeze_unread_on_text_steps:
            self.unread_on_text_steps = {
                p
                for name, p in self.model.named_parameters()
                if name.startswith("decoder.")
                and not text_branch_reads(_jax_name(name).split("/"), config)
            }

    def _batch(self, batch):
        image = _as_tensor(batch["image"])
        if image.dtype == torch.uint8:
            image = image.to(torch.float32) / 255.0
        rgb = image.to(torch.float32).permute(0, 3, 1, 2)  # NHWC → NCHW
        depth = _as_tensor(batch["depth"]).to(torch.float32)
        embodied = _as_tensor(batch["embodied_depth"]).to(torch.float32)
        text = _as_tensor(batch["text_feature"]).to(torch.float32)
        return rgb, depth, embodied, text

    def loss(self, kind: str, batch: dict, eps=None):
        """Forward pass of one step: (loss tensor, {"loss", "silog", "kl"} floats).

        Args:
            kind: "text" or "image".
            batch: see the class docstring.
            eps: text step only: [B, h, w, d] N(0, I) draw (NHWC, as the JAX step's), or None
                for a fresh ``torch.randn``.
        """
        rgb, gt, embodied, text = self._batch(batch)
        if kind == "text":
            b = gt.shape[0]
            h, w = self.config.latent_grid
            if eps is None:
                noise = torch.randn(b, self.config.latent_dim, h, w)
            else:
                noise = _as_tensor(eps).to(torch.float32)
                if tuple(noise.shape) != (b, h, w, self.config.latent_dim):
                    raise InputError(
                        f"eps must be [{b}, {h}, {w}, {self.config.latent_dim}], got "
                        f"{tuple(noise.shape)}"
                    )
                noise = noise.permute(0, 3, 1, 2)
            depth, mu, log_var = self.model.text_branch(text, noise)
            kl = text_kl_loss(mu, log_var)
            weight = self.loss_config.text_kl_weight
        elif kind == "image":
            with torch.no_grad():  # the text VAE is frozen on the image step
                mu, sigma, _ = self.model.text_vae(text)
            depth, eps_tilde = self.model.image_branch(rgb, embodied, mu, sigma)
            kl = eps_batch_kl_loss(eps_tilde)
            weight = self.loss_config.eps_kl_weight
        else:
            raise InputError(f"kind must be 'text' or 'image', got {kind!r}")
        silog = silog_loss(depth, gt, self.loss_config)
        loss = silog + weight * kl
        return loss, {"silog": silog, "kl": kl}

    def gradients(self, kind: str, batch: dict, eps=None) -> tuple[dict, dict[str, np.ndarray]]:
        """(metrics, {JAX path: gradient in JAX layout}) of one step's loss, no update."""
        self.model.zero_grad(set_to_none=True)
        loss, parts = self.loss(kind, batch, eps)
        loss.backward()
        metrics = {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}
        return metrics, jax_layout_gradients(self.model)

    def train_step(self, kind: str, batch: dict, eps=None) -> dict[str, float]:
        """One step of ``kind`` ("text" | "image"): forward, backward, clip, Adam per group.

        Returns {"loss", "silog", "kl", "grad_norm", "learning_rate"} (floats).
        """
        trained = STEP_GROUPS.get(kind)
        if trained is None:
            raise InputError(f"kind must be 'text' or 'image', got {kind!r}")
        self.model.zero_grad(set_to_none=True)
        loss, parts = self.loss(kind, batch, eps)
        loss.backward()
        frozen = self.unread_on_text_steps if kind == "text" else set()
        params = [p for g in trained for p in self.groups[g] if p not in frozen]
        for p in params:
            if p.grad is None:
                # Unread on this step (e.g. the skip projections on a text step without the
                # freeze): the JAX step gives them a zero gradient, which still moves Adam.
                p.grad = torch.zeros_like(p)
        # torch's clip: scale = max_norm / (norm + 1e-6), capped at 1 (the JAX step's form).
        grad_norm = torch.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
        lr = float(self.learning_rate(self.step))
        for g in trained:
            optimizer = self.optimizers[g]
            for group in optimizer.param_groups:
                group["lr"] = lr
            optimizer.step()
            _count_a_step(optimizer, frozen)
        self.step += 1
        return {
            "loss": loss.item(),
            **{k: v.item() for k, v in parts.items()},
            "grad_norm": grad_norm.item(),
            "learning_rate": lr,
        }


def _count_a_step(optimizer: torch.optim.Adam, frozen: set) -> None:
    """Advance Adam's step count of the ``frozen`` parameters of ``optimizer``, whose values and
    moments the step left as they were. The JAX step keeps one count per group, which advances
    for every parameter of a trained group; torch keeps one per parameter and advances it only
    for those with a gradient, so without this the bias correction would differ later."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            if p not in frozen:
                continue
            state = optimizer.state[p]
            if not state:  # never stepped: torch's lazy initial state, as Adam would create it
                state["step"] = torch.zeros((), dtype=torch.float32)
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["step"] += 1


# ------------------------------------------------------------------ timing


def step_runner(
    config: ModelConfig,
    params,
    batch: dict,
    *,
    optimizer_config: OptimizerConfig,
    loss_config: LossConfig,
    learning_rate: Callable[[int], float],
    threads: int,
) -> tuple[dict, Callable[[str], None]]:
    """The peer, ready to be timed step by step beside the JAX steps.

    Args:
        config, params, optimizer_config, loss_config, learning_rate: as :class:`TorchPeer`.
        batch: the JAX bench's host batch (NHWC numpy); converted to tensors once, here.
        threads: ``torch.set_num_threads`` (intra-op threads; the JAX CPU client uses every core).

    Returns:
        ({"torch_version", "threads", "mkldnn", "omp_wait_policy"}, run) where ``run(kind)``
        takes one train step ("text" or "image") and returns when it has finished.
    """
    torch.set_num_threads(threads)
    peer = TorchPeer(
        config,
        params,
        optimizer_config=optimizer_config,
        loss_config=loss_config,
        learning_rate=learning_rate,
    )
    tensors = {k: torch.from_numpy(np.array(v)) for k, v in batch.items()}
    info = {
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "mkldnn": bool(torch.backends.mkldnn.is_available() and torch.backends.mkldnn.enabled),
        # OpenMP threads spin while waiting by default: on a machine busier than its cores
        # the 2-thread steps then run 3-15x slower; OMP_WAIT_POLICY=PASSIVE avoids that.
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
    }

    def run(kind: str) -> None:
        peer.train_step(kind, tensors)  # ends in .item(): the step has finished

    return info, run
