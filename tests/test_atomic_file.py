"""Files written whole or not at all."""

import pytest

from ed_jax.atomic_file import atomic_file


def test_the_file_appears_whole_only_when_the_block_succeeds(tmp_path):
    path = tmp_path / "result.json"
    with atomic_file(path) as f:
        f.write(b"first")
        assert not path.exists()  # nothing visible while writing
    assert path.read_bytes() == b"first"

    with pytest.raises(RuntimeError), atomic_file(path) as f:
        f.write(b"half of the sec")
        raise RuntimeError("killed")
    assert path.read_bytes() == b"first"
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # no temporary left


def test_two_writers_of_one_file_do_not_share_a_temporary(tmp_path):
    path = tmp_path / "cache.npz"
    with atomic_file(path) as a, atomic_file(path) as b:
        assert len(list(tmp_path.iterdir())) == 2  # one temporary each
        a.write(b"from a")
        b.write(b"from b")
    assert path.read_bytes() == b"from a"  # the last to finish wins, each whole
    assert [p.name for p in tmp_path.iterdir()] == ["cache.npz"]
