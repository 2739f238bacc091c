"""The backlog: durable links to raw pairs, reconciled on start, read by `hrstereo batch`."""
import os

from conftest_service import make_frame

from hrstereo.pipeline.files import find_pairs
from hrstereo.service.backlog import Backlog
from hrstereo.service.raw_store import RawStore


def _setup(tmp_path, names):
    store = RawStore(tmp_path / "raw")
    for i, n in enumerate(names):
        store.save(n, make_frame(2 * i), make_frame(2 * i + 1))
    return store, Backlog(tmp_path / "backlog", tmp_path / "raw", tmp_path / "depth")


def test_add_remove(tmp_path):
    store, b = _setup(tmp_path, ["a", "b"])
    assert b.add("a") and not b.add("a")
    assert b.names() == ["a"] and len(b) == 1
    assert os.readlink(tmp_path / "backlog" / "a") == os.path.join("..", "raw", "a")
    assert b.remove("a") and not b.remove("a")


def test_is_a_batch_input(tmp_path):
    store, b = _setup(tmp_path, ["p1", "p2", "p3"])
    b.add("p1"), b.add("p3")
    pairs = find_pairs(tmp_path / "backlog")
    assert [p.name for p in pairs] == ["p1", "p3"]
    assert pairs[0].left.resolve() == (tmp_path / "raw" / "p1" / "im0.png").resolve()


def test_reconcile(tmp_path):
    store, b = _setup(tmp_path, ["q1", "q2", "q3", "q4"])
    b.add("q1"), b.add("q2"), b.add("ghost")
    (tmp_path / "depth" / "q2").mkdir(parents=True)
    (tmp_path / "depth" / "q2" / "result.json").write_text("{}")
    (tmp_path / "depth" / "q4").mkdir()
    (tmp_path / "depth" / "q4" / "result.json").write_text("{}")
    # q3 was queued when the service died: not finished, not in the backlog
    assert b.reconcile(store.names()) == (1, 2)
    assert b.names() == ["q1", "q3"]
