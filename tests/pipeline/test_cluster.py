"""hrstereo batch on Dask distributed: a real LocalCluster of 2 worker processes, no mocks.

Faults are real too: a worker is SIGKILLed while it holds a pair (found by the pair's OS lock
in /proc), and the whole command (client and scheduler) is SIGKILLed mid-campaign.
"""
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

from hrstereo.cli import main
from hrstereo.pipeline.files import LOCK
from hrstereo.pipeline.manifest import MANIFEST, latest, read_manifest
from hrstereo.synthetic import make_scene

distributed = pytest.importorskip("distributed", reason="the cluster extra is not installed")

GOOD = ["p0", "p1", "p2", "p4", "p5"]
#: result.json entries that say when and how fast, not what
_WHEN = ("created_utc", "timings_s", "write_s")


def _write_pairs(root, size):
    h, w = size
    for i in range(6):
        s = make_scene(h, w, seed=40 + i)
        d = root / f"p{i}"
        d.mkdir(parents=True)
        cv2.imwrite(str(d / "im0.png"), s.left[:, :, ::-1])
        cv2.imwrite(str(d / "im1.png"), s.right[:, :, ::-1])
    (root / "p3" / "im1.png").write_bytes(b"\x89PNG truncated")  # the corrupt one
    return root


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """6 small generated pairs in Middlebury layout, p3 corrupt."""
    return _write_pairs(tmp_path_factory.mktemp("pairs"), (120, 160))


@pytest.fixture(scope="module")
def slow_pairs(tmp_path_factory):
    """The same, large enough (about 1 s a pair on one thread) to be caught mid-pair."""
    return _write_pairs(tmp_path_factory.mktemp("slow"), (480, 640))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from conftest_models import build_model
    return build_model(tmp_path_factory.mktemp("m") / "m.onnx", disparity=6.0,
                       log_variance=2.0, max_disparity=32)


def _batch(src, out, *more):
    return ["batch", str(src), "--out", str(out), "--guide", "coarse", "--threads", "1", *more]


def _cli(args):
    """The command in its own process group (so the test can kill all of it)."""
    return subprocess.Popen([sys.executable, "-m", "hrstereo.cli", *args], start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _lock_holders(out):
    """{pair name: pid} of the processes that hold a pair folder's lock open now."""
    locks = {str(p): p.parent.name for p in Path(out).glob(f"*/{LOCK}")}
    held = {}
    if not locks:
        return held
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target in locks:
                    held[locks[target]] = int(proc.name)
        except OSError:  # the process ended meanwhile
            continue
    return held


def _kill_when_held(out, pair=None, timeout=60, proc=None):
    """SIGKILL the process that holds ``pair``'s lock (any pair's if None); returns the pair."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        held = _lock_holders(out)
        chosen = pair if pair in held else (next(iter(held), None) if pair is None else None)
        if chosen is not None:
            os.kill(held[chosen], signal.SIGKILL)
            while _lock_holders(out).get(chosen) == held[chosen]:  # until it is gone
                time.sleep(0.005)
            return chosen
        assert proc is None or proc.poll() is None, proc.communicate()
        time.sleep(0.005)
    raise AssertionError(f"no process held {pair or 'a pair'} within {timeout} s")


def _manifest(out):
    return read_manifest(Path(out) / MANIFEST)


def _debris(out):
    return [p for p in Path(out).rglob(".*") if p.is_file()]


def test_two_workers_give_the_serial_files_bit_for_bit(tmp_path, pairs, model, capsys):
    args = ["--guide", "psmnu", "--model", str(model)]
    serial, dask = tmp_path / "serial", tmp_path / "dask"
    assert main([*_batch(pairs, serial), *args]) == 1
    capsys.readouterr()
    assert main([*_batch(pairs, dask, "--workers", "2"), *args]) == 1
    err = capsys.readouterr().err
    assert "6 pairs: 5 processed, 0 already done with these parameters, 1 failed" in err
    assert "p3: cannot read image" in err
    for name in GOOD:
        files = sorted(p.name for p in (serial / name).iterdir())
        assert files == sorted(p.name for p in (dask / name).iterdir())
        for f in files:
            a, b = (serial / name / f).read_bytes(), (dask / name / f).read_bytes()
            if f == "result.json":
                a, b = ({k: v for k, v in json.loads(x).items() if k not in _WHEN} for x in (a, b))
            assert a == b, f"{name}/{f} differs"
    assert not (dask / "p3").exists()
    records = _manifest(dask)
    assert sorted(r["pair"] for r in records) == sorted([*GOOD, "p3"])
    state = latest(records)
    assert {n: r["status"] for n, r in state.items()} == {**dict.fromkeys(GOOD, "done"),
                                                         "p3": "failed"}
    assert "cannot read image" in state["p3"]["error"]
    sha = hashlib.sha256(model.read_bytes()).hexdigest()
    assert {r["model_sha256"] for n, r in state.items() if n != "p3"} == {sha}
    assert all(r["worker"].startswith("tcp://127.0.0.1:") and r["hrstereo"] for r in records)
    assert all(0 < r["seconds"] < 30 for r in records if r["status"] == "done")
    # the serial batch writes the same manifest, its worker being this process
    assert {r["worker"] for r in _manifest(serial)} == {f"{os.uname().nodename}:{os.getpid()}"}


def test_a_worker_killed_mid_pair_costs_only_a_retry(tmp_path, slow_pairs):
    out = tmp_path / "out"
    proc = _cli(_batch(slow_pairs, out, "--workers", "2"))
    killed = _kill_when_held(out, proc=proc)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 1, err
    assert "5 processed, 0 already done with these parameters, 1 failed" in err
    records = _manifest(out)
    done = [r["pair"] for r in records if r["status"] == "done"]
    assert sorted(done) == GOOD  # each good pair once, the killed one on its retry
    assert killed in GOOD and (out / killed / "result.json").is_file()
    assert _debris(out) == []  # no temporary file, test file or lock left


def test_a_pair_that_kills_its_worker_twice_is_failed_not_retried_forever(tmp_path, slow_pairs):
    out = tmp_path / "out"
    proc = _cli(_batch(slow_pairs, out, "--workers", "2"))
    victim = _kill_when_held(out, proc=proc)
    _kill_when_held(out, victim, proc=proc)  # its retry, on whichever worker took it
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 1, err
    state = latest(_manifest(out))
    assert state[victim]["status"] == "failed"
    assert "worker process died 2 times while on it" in state[victim]["error"]
    assert sorted(n for n, r in state.items() if r["status"] == "done") == \
        sorted(set(GOOD) - {victim})
    assert "4 processed, 0 already done with these parameters, 2 failed" in err
    assert not (out / victim / "result.json").exists() and _debris(out) == []


def test_a_campaign_killed_whole_resumes_where_it_stopped(tmp_path, slow_pairs):
    out = tmp_path / "out"
    proc = _cli(_batch(slow_pairs, out, "--workers", "2"))
    end = time.monotonic() + 120
    # the first pair counted: kill client, scheduler and workers at once
    while not (out / MANIFEST).is_file() or not (out / MANIFEST).read_text():
        assert time.monotonic() < end and proc.poll() is None
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    first = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("*/result.json")}
    read = _manifest(out)  # readable after the kill
    assert {r["pair"] for r in read if r["status"] == "done"} <= set(first)
    again = _cli(_batch(slow_pairs, out, "--workers", "2"))
    _, err = again.communicate(timeout=180)
    assert again.returncode == 1, err
    assert f"{5 - len(first)} processed, {len(first)} already done with these parameters, " \
           "1 failed" in err
    for name, stamp in first.items():  # skipped, not redone
        assert (out / name / "result.json").stat().st_mtime_ns == stamp
    assert all((out / n / "result.json").is_file() for n in GOOD)
    state = latest(_manifest(out))
    assert {n for n, r in state.items() if r["status"] in ("done", "skipped")} == set(GOOD)
    assert _debris(out) == []


def test_an_existing_cluster_by_address_and_by_scheduler_file(tmp_path, pairs, caplog):
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  resources={"MEMORY": 4e9}, dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert main(_batch(pairs, tmp_path / "a", "--scheduler", address)) == 1
        assert sorted(p.parent.name for p in (tmp_path / "a").glob("*/result.json")) == GOOD
        with distributed.Client(cluster) as client:
            file = tmp_path / "scheduler.json"
            client.write_scheduler_file(str(file))
        assert main(_batch(pairs, tmp_path / "b", "--scheduler", str(file))) == 1
        assert len(list((tmp_path / "b").glob("*/result.json"))) == 5


def test_workers_without_the_memory_a_pair_needs_is_one_clear_error(tmp_path, pairs, capsys):
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  resources={"MEMORY": 1e3}, dashboard_address=None) as cluster:
        rc = main(_batch(pairs, tmp_path, "--scheduler", cluster.scheduler_address))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "a pair needs about 4.6 MiB and the largest worker offers MEMORY=0.0 MiB" in err[0]


def test_a_bad_scheduler_address_is_one_clear_error_within_seconds(tmp_path, pairs, capsys):
    t0 = time.monotonic()
    rc = main(_batch(pairs, tmp_path, "--scheduler", "tcp://127.0.0.1:9"))
    took = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and took < 15, took
    assert len(err) == 1 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 5 s" \
        in err[0]


def _without_dask(code):
    # a real ImportError, as on a machine without the extra: the import system refuses it
    prelude = "import sys; sys.modules['distributed'] = None; sys.modules['dask'] = None\n"
    return subprocess.run([sys.executable, "-c", prelude + code], capture_output=True, text=True,
                          timeout=120)


def test_workers_without_the_extra_names_it(tmp_path, pairs):
    r = _without_dask("from hrstereo.cli import main\nsys.exit(main(%r))"
                      % _batch(pairs, tmp_path, "--workers", "2"))
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1, r.stderr
    assert "pip install 'hrstereo[cluster]'" in err[0]


def test_the_plain_batch_never_imports_dask(tmp_path, pairs):
    args = ["batch", str(pairs), "--out", str(tmp_path), "--guide", "coarse"]
    code = ("from hrstereo.cli import main\nrc = main(%r)\n"
            "print(rc, sorted(m for m in sys.modules if m.split('.')[0] in ('dask', "
            "'distributed')))" % (args,))
    r = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True,
                       text=True, timeout=120)
    assert r.stdout.split() == ["1", "[]"], r.stderr


def test_the_manifest_reads_after_a_cut_mid_line(tmp_path, caplog):
    from hrstereo.pipeline.manifest import Manifest
    m = Manifest(tmp_path)
    m.append("a", "done", seconds=1.23456, worker="w", model_sha256="s", version="v")
    m.append("b", "failed", error="cannot read image")
    with open(m.path, "a") as f:
        f.write('{"pair": "c", "sta')  # the power went mid-line
    assert [r["pair"] for r in read_manifest(m.path)] == ["a", "b"]
    m.append("a", "skipped")  # the next run: its line starts a line of its own
    records = read_manifest(m.path)
    assert [r["pair"] for r in records] == ["a", "b", "a"] and records[0]["seconds"] == 1.235
    assert "manifest.jsonl:3: not a JSON line" in caplog.text
    assert {n: r["status"] for n, r in latest(records).items()} == {"a": "skipped", "b": "failed"}
    with pytest.raises(ValueError, match="status must be one of"):
        m.append("d", "ok")


def test_a_killed_writers_temporary_files_go_with_the_next_run(tmp_path, pairs):
    from hrstereo.pipeline import Pipeline
    from hrstereo.pipeline.files import find_pairs, run_batch
    folder = tmp_path / "p0"
    folder.mkdir()
    for debris in (".disparity.pfm.k2j4x.tmp", ".result.json.0a9z.tmp", LOCK):
        (folder / debris).write_bytes(b"half")
    spec = [p for p in find_pairs(pairs) if p.name == "p0"]
    assert run_batch(Pipeline(guide="coarse"), spec, tmp_path).done == ["p0"]
    assert _debris(tmp_path) == [] and (folder / "result.json").is_file()


def test_losing_the_scheduler_counts_the_rest_as_not_run(tmp_path, slow_pairs):
    # a real scheduler and worker in processes of their own; the scheduler is SIGKILLed
    file = tmp_path / "scheduler.json"
    dask_cli = [sys.executable, "-m", "distributed.cli"]
    sched = subprocess.Popen([*dask_cli[:2], "distributed.cli.dask_scheduler", "--host",
                              "127.0.0.1", "--port", "0", "--dashboard-address", ":0",
                              "--no-dashboard", "--scheduler-file", str(file)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        end = time.monotonic() + 60
        while not file.is_file():
            assert time.monotonic() < end and sched.poll() is None
            time.sleep(0.05)
        worker = subprocess.Popen([*dask_cli[:2], "distributed.cli.dask_worker",
                                   "--scheduler-file", str(file), "--nthreads", "1",
                                   "--resources", "MEMORY=4e9", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out = tmp_path / "out"
        proc = _cli(_batch(slow_pairs, out, "--scheduler", str(file)))
        end = time.monotonic() + 120
        while not (out / MANIFEST).is_file() or not (out / MANIFEST).read_text():
            assert time.monotonic() < end and proc.poll() is None, proc.communicate()
            time.sleep(0.01)
        sched.kill()
        _, err = proc.communicate(timeout=120)
    finally:
        for p in (sched, worker):
            if p is not None:
                p.kill()
                p.wait()
    # the command ends on its own summary (Dask's client logs its reconnect attempts first)
    assert proc.returncode == 1, err
    assert "ERROR   hrstereo.cli: 6 pairs:" in err, err  # the summary: main returned
    assert "not run (the cluster was lost: run again to resume)" in err
    ended = len(_manifest(out))
    assert f"lost the Dask scheduler: {6 - ended} pairs not run" in err
    assert 1 <= ended < 6


def test_each_worker_builds_its_pipeline_once_and_honours_memory(tmp_path, slow_pairs):
    # one worker of 2 threads whose MEMORY holds one pair: the pairs run one at a time, on
    # one pipeline built once
    from hrstereo.pipeline.ppsr import pipeline_peak_bytes
    need = pipeline_peak_bytes(640, 480, 40.0)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True,
                                  resources={"MEMORY": 1.5 * need},
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            client.run(_count_pipeline_builds)
            assert main(_batch(slow_pairs, tmp_path, "--scheduler",
                               cluster.scheduler_address)) == 1
            (built,) = client.run(lambda: __import__("hrstereo.pipeline").pipeline.BUILT).values()
    assert built == 1
    spans = sorted((_when(r["started_utc"]), _when(r["started_utc"]) + r["seconds"])
                   for r in _manifest(tmp_path) if r["status"] == "done")
    assert len(spans) == 5
    assert all(b[0] >= a[1] - 0.01 for a, b in zip(spans, spans[1:]))  # never two at once


def _count_pipeline_builds():
    import hrstereo.pipeline as hp
    real = hp.Pipeline.__init__
    hp.BUILT = 0

    def init(self, *a, **k):
        hp.BUILT += 1
        real(self, *a, **k)
    hp.Pipeline.__init__ = init


def _when(text):
    import datetime
    return datetime.datetime.fromisoformat(text).timestamp()


def test_more_workers_than_memory_holds_is_one_clear_error(tmp_path, pairs, capsys):
    rc = main(_batch(pairs, tmp_path, "--workers", "100000"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "workers get" in err[0] and "use --workers" in err[0] and "or fewer" in err[0]


def test_two_pairs_for_one_output_folder_is_one_clear_error(tmp_path, pairs, capsys):
    src = tmp_path / "lr"
    (src / "left").mkdir(parents=True)
    (src / "right").mkdir()
    for ext in (".png", ".tiff"):
        img = cv2.imread(str(pairs / "p0" / "im0.png"))
        for side in ("left", "right"):
            cv2.imwrite(str(src / side / f"a{ext}"), img)
    rc = main(_batch(src, tmp_path / "out"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "would hold two pairs each, e.g. 'a'" in err[0]
    assert not (tmp_path / "out" / "a").exists()


def test_force_redoes_done_pairs_on_the_cluster_too(tmp_path, pairs):
    # the worker's retry shortcut (a pair found written) must not stand in for --force
    assert main(_batch(pairs, tmp_path)) == 1
    stamps = {n: (tmp_path / n / "result.json").stat().st_mtime_ns for n in GOOD}
    assert main(_batch(pairs, tmp_path, "--workers", "2", "--force")) == 1
    assert all((tmp_path / n / "result.json").stat().st_mtime_ns > stamps[n] for n in GOOD)
    last = latest(_manifest(tmp_path))
    assert not any(last[n].get("written_before") for n in GOOD)


def test_two_campaigns_on_one_scheduler_do_not_share_tasks(tmp_path, pairs):
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  resources={"MEMORY": 4e9}, dashboard_address=None) as cluster:
        runs = [_cli(_batch(pairs, tmp_path / o, "--scheduler", cluster.scheduler_address))
                for o in ("a", "b")]
        for r in runs:
            _, err = r.communicate(timeout=180)
            assert r.returncode == 1, err
    for o in ("a", "b"):
        assert sorted(p.parent.name for p in (tmp_path / o).glob("*/result.json")) == GOOD


def test_local_workers_declare_the_memory_below_the_pause_threshold(pairs):
    import psutil
    from hrstereo.cluster import WORKER_BASELINE_BYTES, local_client
    with local_client(distributed, 2, 1 << 20) as client:
        info = client.scheduler_info()["workers"].values()
        memory = psutil.virtual_memory().total // 2
        assert [w["resources"]["MEMORY"] for w in info] == \
            [int(memory * 0.8) - WORKER_BASELINE_BYTES] * 2
        assert [w["nthreads"] for w in info] == [1, 1]
        env = client.run(lambda: __import__("os").environ.get("MALLOC_TRIM_THRESHOLD_"))
        assert set(env.values()) == {None}
