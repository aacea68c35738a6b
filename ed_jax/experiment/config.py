"""The configuration of one experiment: frozen keyword-only dataclasses, read and written as JSON.

`ExperimentConfig` holds everything a run depends on (model, data, text encoder, optimiser,
loss, step budget, seeds); a run directory's ``config.json`` is ``to_dict(config)`` and
``config_from_dict`` reads it back (missing keys take their defaults, unknown keys are an
error). The presets (``tiny``, ``small``, ``paper``) and their sweeps are in
``experiments/configs/``; dotted command-line overrides in :mod:`ed_jax.experiment.overrides`.
"""

from __future__ import annotations

import dataclasses

from ed_jax.errors import InputError
from ed_jax.experiment.overrides import from_dict, to_dict
from ed_jax.models import ModelConfig, model_config
from ed_jax.text import TextEncoderSettings
from ed_jax.train.losses import LossConfig
from ed_jax.train.train_state import OptimizerConfig

#: The synthetic roads' prior settings, defined here once: ``data_pipelines.synthetic``'s
#: ``prior_camera`` and ``label_noise`` import them (the library cannot import those).
PRIOR_CAMERAS = ("nominal", "estimated", "noisy", "true")
LABEL_NOISE_MODES = ("espnetv2", "none")


def check_prior_settings(prior_camera: str, label_noise: str) -> None:
    """Raises InputError unless both are known values (`PRIOR_CAMERAS`, `LABEL_NOISE_MODES`)."""
    if prior_camera not in PRIOR_CAMERAS:
        raise InputError(f"prior_camera must be one of {PRIOR_CAMERAS}, got {prior_camera!r}")
    if label_noise not in LABEL_NOISE_MODES:
        raise InputError(f"label_noise must be one of {LABEL_NOISE_MODES}, got {label_noise!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class DataConfig:
    """Where examples come from.

    Attributes:
      dataset: "synthetic_roads" (built in, generated in memory and cached) or
        "kitti_eigen" (TFDS builder; needs the manual download, see data_pipelines).
      num_train: synthetic training examples (rendered once, then cached).
      num_eval: synthetic examples per evaluation split (test, test_shifted, val).
      seed: synthetic data seed.
      data_dir: TFDS data directory (KITTI); "" = TFDS's default (``~/tensorflow_datasets``).
      cache_dir: folder for rendered arrays and text-feature caches; "" = ``~/.cache/ed_jax``.
      eval_protocol: name in ``ed_jax.eval.protocols.PROTOCOLS`` (KITTI: one of the
        ``kitti_eigen_*`` protocols).
      tfds_config: builder config of the prepared ``kitti_eigen`` data set in ``data_dir``
        ("with_text": labels, captions, embodied depth and depth text, what the full model
        reads; "default": image, depth and camera only, enough for Table 6 row 1; or the
        name of a custom ``KittiEigenConfig``).
      prior_camera: synthetic roads: the camera plane their embodied depth and text assume
        ("nominal": the paper's fixed KITTI mounting, 1.65 m and level, for every frame;
        "estimated": the nominal plane corrected per example from its image and labels;
        "noisy": the true plane with errors calibrated on real KITTI frames; "true": the
        renderer's plane, an oracle; see ``data_pipelines.synthetic.prior_camera``).
      label_noise: synthetic roads: the labels their embodied depth and text read
        ("espnetv2": the renderer's labels through a noise model fitted to ESPNetv2 on KITTI,
        objects from connected components; "none": the exact labels and instances, an
        oracle; see ``data_pipelines.synthetic.label_noise``).
    """

    dataset: str = "synthetic_roads"
    num_train: int = 400
    num_eval: int = 64
    seed: int = 0
    data_dir: str = ""
    cache_dir: str = ""
    eval_protocol: str = "synthetic_roads"
    tfds_config: str = "with_text"
    prior_camera: str = "nominal"
    label_noise: str = "espnetv2"

    def __post_init__(self):
        if self.dataset not in ("synthetic_roads", "kitti_eigen"):
            raise InputError(
                f"dataset must be 'synthetic_roads' or 'kitti_eigen', got {self.dataset!r}"
            )
        # A KITTI number scored without the Garg/Eigen crop would not be comparable with any
        # published one, so the protocol must be one of KITTI's.
        if self.dataset == "kitti_eigen" and not self.eval_protocol.startswith("kitti_eigen"):
            raise InputError(
                "eval_protocol must be a KITTI protocol (kitti_eigen_garg_full, "
                "kitti_eigen_garg_kb or kitti_eigen_eigen_crop) with dataset 'kitti_eigen', "
                f"got {self.eval_protocol!r}"
            )
        if not self.tfds_config:
            raise InputError(
                f"tfds_config must name a kitti_eigen config, got {self.tfds_config!r}"
            )
        check_prior_settings(self.prior_camera, self.label_noise)
        if self.num_train < 1 or self.num_eval < 1:
            raise InputError(
                f"num_train and num_eval must be >= 1, got {self.num_train} and {self.num_eval}"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    """One training run.

    Attributes:
      name: preset name (recorded in config.json).
      model: network sizes and the Table 6 switches.
      data: data source.
      text: text encoder used (frozen) to precompute one feature per example; with a trained
        text encoder (``model.text_encoder`` "finetune" or "embedding") only its tokenizer.
      optimizer: Adam, schedule, clip.
      loss: SiLog form and KL weights.
      batch_size: global batch (split over the devices of the data mesh).
      total_steps: global steps (text + image steps together).
      p_text: probability of a text step (WorDepth: alter_prob, 0.1 by default in its train.py,
        0.01 in its KITTI configuration; the paper states no value).
      seed: model initialisation, per-step keys and step choice.
      log_every: steps between rows of metrics.jsonl.
      checkpoint_every: steps between checkpoints (and always at the end).
      num_devices: devices of the data mesh (0 = all).
      distributed: call jax.distributed.initialize() first (multi-host).
      figure_examples: test examples drawn in the final figure.
      uncertainty_samples: latent samples for the uncertainty map.
    """

    name: str = "custom"
    model: ModelConfig = dataclasses.field(default_factory=lambda: model_config("small"))
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    text: TextEncoderSettings = dataclasses.field(
        default_factory=lambda: TextEncoderSettings(preset="tiny")
    )
    optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    batch_size: int = 8
    total_steps: int = 300
    p_text: float = 0.5
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 100
    num_devices: int = 0
    distributed: bool = False
    figure_examples: int = 3
    uncertainty_samples: int = 8

    def __post_init__(self):
        if self.batch_size < 1 or self.total_steps < 1:
            raise InputError(
                f"batch_size and total_steps must be >= 1, got {self.batch_size} and "
                f"{self.total_steps}"
            )
        if not 0.0 <= self.p_text <= 1.0:
            raise InputError(f"p_text must be in [0, 1], got {self.p_text}")
        if self.log_every < 1 or self.checkpoint_every < 1:
            raise InputError(
                f"log_every and checkpoint_every must be >= 1, got {self.log_every} and "
                f"{self.checkpoint_every}"
            )
        if self.model.text_encoder_trained and not self.text.random_weights:
            # The trained encoders start from their own random initialisation; a checkpoint
            # given here would be silently unused.
            raise InputError(
                f"text.weights {self.text.weights!r} cannot be used with model.text_encoder="
                f"{self.model.text_encoder!r}: a trained text encoder starts from random "
                "weights (loading a checkpoint into it is not supported); unset text.weights or "
                "use model.text_encoder=frozen"
            )
        if self.loss.max_depth > self.model.max_depth:
            raise InputError(
                f"loss.max_depth {self.loss.max_depth} exceeds model.max_depth "
                f"{self.model.max_depth}"
            )

    @property
    def effective_p_text(self) -> float:
        """p_text, or 0 for models without a text VAE (Table 6 rows 1–3)."""
        return self.p_text if self.model.uses_text else 0.0


def config_from_dict(data: dict) -> ExperimentConfig:
    """Inverse of ``to_dict(config)`` (reads config.json / checkpoint configs)."""
    return from_dict(ExperimentConfig, data)


__all__ = ["DataConfig", "ExperimentConfig", "config_from_dict", "to_dict"]
