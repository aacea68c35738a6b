"""Resumable in-memory batches, the metrics log on resume, and the result figure."""

import json

import numpy as np
import pytest

from ed_jax.eval.figures import save_result_figure
from ed_jax.train.batches import ArrayBatchIterator
from ed_jax.train.loop import MetricsLog


def test_batches_are_seeded_fixed_size_and_resume_exactly():
    arrays = {"x": np.arange(10), "y": np.arange(10) * 2}
    it = ArrayBatchIterator(arrays, 3, seed=1)
    first = [next(it) for _ in range(4)]  # 3 batches per epoch (one example dropped), then epoch 1
    assert all(b["x"].shape == (3,) for b in first)
    assert np.array_equal(first[0]["y"], 2 * first[0]["x"])
    epoch0 = np.concatenate([b["x"] for b in first[:3]])
    assert len(set(epoch0)) == 9  # no repeats within an epoch
    state = json.loads(json.dumps(it.get_state()))
    expected = [next(it)["x"] for _ in range(5)]
    other = ArrayBatchIterator(arrays, 3, seed=1)
    other.set_state(state)
    assert all(np.array_equal(next(other)["x"], e) for e in expected)
    in_order = ArrayBatchIterator(arrays, 5, shuffle=False)
    assert next(in_order)["x"].tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="batch_size"):
        ArrayBatchIterator(arrays, 11)
    with pytest.raises(ValueError, match="equally long"):
        ArrayBatchIterator({"x": np.arange(3), "y": np.arange(4)}, 1)
    with pytest.raises(ValueError, match="seed"):
        other.set_state({**state, "seed": 5})


def test_metrics_log_keeps_one_trajectory_on_resume(tmp_path):
    rows = [{"step": s, "train/loss": 1.0 / s} for s in range(1, 7)]
    rows.append({"step": 6, "test/abs_rel": 0.1})
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"st')
    log = MetricsLog(tmp_path, resume_step=4, tensorboard=False)
    log.write(5, {"loss": 0.5})
    log.close()
    kept = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in kept] == [1, 2, 3, 4, 5]
    assert kept[-1] == {"step": 5, "train/loss": 0.5}
    MetricsLog(tmp_path, resume_step=None, tensorboard=False).close()  # fresh run: emptied
    assert (tmp_path / "metrics.jsonl").read_text() == ""


def test_result_figure_has_one_row_per_example(tmp_path):
    import matplotlib.image

    n, h, w = 2, 16, 48
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 50, (n, h, w)).astype(np.float32)
    path = save_result_figure(
        tmp_path / "f" / "fig.png",
        images=rng.integers(0, 255, (n, h, w, 3), dtype=np.uint8),
        predictions=depth * 1.1,
        ground_truth=np.where(depth > 10, depth, 0.0),
        embodied_depth=depth,
        text_depth=depth,
        uncertainty=depth * 0.01,
        title="test",
    )
    picture = matplotlib.image.imread(path)
    assert picture.shape[1] > picture.shape[0] * 2  # 7 panels side by side, 2 rows
