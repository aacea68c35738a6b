"""Training: losses, the split train state, the two alternating jitted steps, the loop,
checkpoints (orbax) and data parallelism.

Typical use::

    graphdef, state = create_train_state(model, make_optimizer(OptimizerConfig()), key)
    steps = make_train_steps(graphdef, optimizer, loss_config=LossConfig(), learning_rate=lr)
    state, metrics = steps("text" or "image", state, batch)
"""

from ed_jax.train.batches import ArrayBatchIterator
from ed_jax.train.checkpoints import Checkpointer
from ed_jax.train.loop import NonFiniteLossError, train_loop
from ed_jax.train.losses import (
    LossConfig,
    eps_batch_kl_loss,
    eps_gaussian_kl_loss,
    silog_loss,
    text_kl_loss,
)
from ed_jax.train.schedules import polynomial_lr
from ed_jax.train.step_choice import StepChooser
from ed_jax.train.steps import TrainSteps, make_train_steps
from ed_jax.train.train_state import (
    GROUPS,
    STEP_GROUPS,
    OptimizerConfig,
    TrainState,
    create_train_state,
    make_optimizer,
    split_model,
)

__all__ = [
    "GROUPS",
    "STEP_GROUPS",
    "ArrayBatchIterator",
    "Checkpointer",
    "LossConfig",
    "NonFiniteLossError",
    "OptimizerConfig",
    "StepChooser",
    "TrainState",
    "TrainSteps",
    "create_train_state",
    "eps_batch_kl_loss",
    "eps_gaussian_kl_loss",
    "make_optimizer",
    "make_train_steps",
    "polynomial_lr",
    "silog_loss",
    "split_model",
    "text_kl_loss",
    "train_loop",
]
