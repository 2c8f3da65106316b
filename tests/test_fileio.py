"""alp.fileio: a write replaces the file whole or leaves it as it was, and leaves no temp file."""
import json
import os

import numpy as np
import pytest
import torch

from alp.fileio import atomic_open, atomic_path, atomic_torch_save, atomic_write_json, atomic_write_text


def test_a_failed_write_keeps_the_old_file_and_removes_the_temp(tmp_path):
    p = tmp_path / "a.json"
    atomic_write_json(p, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_open(p) as f:
            f.write('{"v": 2, "half')
            raise RuntimeError("killed mid-write")
    assert json.loads(p.read_text()) == {"v": 1}
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.json"]


def test_the_temp_sits_beside_the_target_and_ends_in_tmp(tmp_path):
    p = tmp_path / "grid.png"
    with atomic_path(p) as tmp:
        assert tmp.parent == tmp_path and tmp.name == "grid.png.tmp"  # alp.data.coco's cleanup globs *.tmp
        tmp.write_bytes(b"x")
        assert not p.exists()  # nothing at the target until the block ends
    with atomic_path(p, unique=True) as tmp:
        assert tmp.name == f"grid.png.{os.getpid()}.tmp"
        tmp.write_bytes(b"y")
    assert p.read_bytes() == b"y"


def test_writers_round_trip(tmp_path):
    atomic_write_text(tmp_path / "d" / "t.txt", "é\n", mkdir=True)
    assert (tmp_path / "d" / "t.txt").read_text(encoding="utf-8") == "é\n"
    atomic_write_json(tmp_path / "j.json", {"b": 1, "a": [1.5]}, sort_keys=True)
    assert (tmp_path / "j.json").read_text() == '{\n "a": [\n  1.5\n ],\n "b": 1\n}\n'
    atomic_torch_save({"w": torch.arange(3)}, tmp_path / "ck" / "m.pt")
    assert torch.equal(torch.load(tmp_path / "ck" / "m.pt")["w"], torch.arange(3))
    with atomic_open(tmp_path / "c.npz", "wb", fsync=True) as f:  # numpy appends no ".npz" to a file object
        np.savez(f, a=np.arange(4))
    assert np.load(tmp_path / "c.npz")["a"].tolist() == [0, 1, 2, 3]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.npz", "ck", "d", "j.json"]


def test_atomic_open_refuses_append(tmp_path):
    with pytest.raises(ValueError, match="'a'"):
        with atomic_open(tmp_path / "x", "a"):
            pass
