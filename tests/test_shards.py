import json

import numpy as np
import pytest

from mgt.data.shards import Shard, list_shards, remove_partial_shards, write_shard


def _samples(k=3):
    return [{"a": np.full((2, 3), i, np.float32), "b": np.arange(4, dtype=np.int8) + i} for i in range(k)]


def test_write_read_round_trip(tmp_path):
    path = write_shard(tmp_path / "s" / "shard_00000", _samples(), [{"i": i} for i in range(3)], {"seed": 1})
    shard = Shard(path)
    assert len(shard) == 3 and shard.info["seed"] == 1
    s = shard.get(2)
    np.testing.assert_array_equal(s["a"], np.full((2, 3), 2, np.float32))
    assert s["meta"] == {"i": 2} and s["b"].dtype == np.int8
    assert isinstance(shard.array("a"), np.memmap)
    assert list_shards(tmp_path / "s") == [path]
    with pytest.raises(IndexError):
        shard.get(3)


def test_interrupted_write_leaves_nothing(tmp_path):
    bad = _samples()
    bad[1] = {"a": bad[1]["a"]}  # missing field -> error before anything is renamed into place
    with pytest.raises(ValueError, match="sample 1 has fields"):
        write_shard(tmp_path / "shard_00000", bad, [{}] * 3)
    assert not any(tmp_path.iterdir())


def test_partial_folders_are_cleaned_and_ignored(tmp_path):
    (tmp_path / "shard_00001.tmp-abc").mkdir()
    write_shard(tmp_path / "shard_00000", _samples(1), [{}])
    assert [p.name for p in list_shards(tmp_path)] == ["shard_00000"]
    assert [p.name for p in remove_partial_shards(tmp_path)] == ["shard_00001.tmp-abc"]


def test_corrupt_shards_name_the_file(tmp_path):
    path = write_shard(tmp_path / "shard_00000", _samples(), [{}] * 3)
    (path / "a.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match=r"corrupt shard: cannot read .*a\.npy"):
        Shard(path).array("a")
    path2 = write_shard(tmp_path / "shard_00001", _samples(), [{}] * 3)
    (path2 / "b.npy").unlink()
    with pytest.raises(ValueError, match=r"b\.npy is missing"):
        Shard(path2).validate()
    (path / "meta.json").write_text("{")
    with pytest.raises(ValueError, match="cannot read meta.json"):
        Shard(path)
    info = {"format": 1, "count": 2, "fields": {}, "samples": [{}]}
    (path / "meta.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="1 sample entries for count 2"):
        Shard(path)
    np.save(path / "a.npy", np.zeros((5, 2, 3), np.float32))
    fields = {"a": {"shape": [2, 3], "dtype": "<f4"}}
    (path / "meta.json").write_text(json.dumps({**info, "count": 1, "fields": fields}))
    with pytest.raises(ValueError, match="has shape"):
        Shard(path).array("a")
