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


def _write_many(path: str, k: int) -> None:
    from alp.reproduce.node import write_json

    for i in range(200):
        write_json({"writer": k, "i": i}, __import__("pathlib").Path(path))


def test_two_processes_writing_one_reproduce_record_never_lose_the_rename(tmp_path, monkeypatch):
    """Two `alp reproduce` runs on one cache both write last_run.json (CI failure of stop 38: the
    second os.replace of a shared NAME.tmp found it gone). Exact check: the temporary name of a
    reproduce record carries the writer's pid; then two processes writing the same file 200 times
    each end with a whole record and no leftover temporary file."""
    import multiprocessing as mp

    from alp.reproduce import node

    seen = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (seen.append(str(a)), real(a, b)))
    node.write_json({"a": 1}, tmp_path / "last_run.json")
    monkeypatch.undo()
    assert seen == [str(tmp_path / f"last_run.json.{os.getpid()}.tmp")]

    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_write_many, args=(str(tmp_path / "shared.json"), k)) for k in (0, 1)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    rec = json.loads((tmp_path / "shared.json").read_text())
    assert rec["i"] == 199 and rec["writer"] in (0, 1)
    assert not list(tmp_path.glob("*.tmp"))
