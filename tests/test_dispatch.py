"""A sweep's runs on the process pool or a Dask cluster give the same records, and a journal resumes a sweep."""

from __future__ import annotations

import json
import os
import signal

import pytest

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.dispatch import ClusterSpec, Journal, config_key, parse_cluster, record_of, run_records
from vhfi.dynamics.run_config import RunConfig

BASE = RunConfig(kp=1000.0, duration_s=0.1, settle_s=0.0)
# Four distinct runs, two of them diverging from the others early (zoh at a long latency).
CONFIGS = [BASE.replace(mode=m, latency_ticks=L) for m in ("interp", "zoh") for L in (1, 120)]


def shas(records) -> list[str]:
    return [r["trajectory_sha256"] for r in records]


@pytest.fixture(scope="module")
def pool_records():
    return run_records(CONFIGS, workers=2)


def test_the_pool_keeps_the_input_order_and_the_runs_differ(pool_records):
    assert [(r["mode"], r["latency_ticks"]) for r in pool_records] == [("interp", 1), ("interp", 120), ("zoh", 1),
                                                                        ("zoh", 120)]  # fmt: skip
    assert len(set(shas(pool_records))) == len(CONFIGS)
    assert shas(pool_records)[:1] == [record_of(CONFIGS[0])["trajectory_sha256"]]


def test_a_journal_resumes_a_sweep_without_rerunning_what_finished(pool_records, tmp_path):
    journal = Journal(tmp_path / "map.json.runs.jsonl")
    for cfg, record in zip(CONFIGS[:2], pool_records[:2]):  # a sweep stopped after two runs
        journal.append(config_key(cfg), record)
    with journal.path.open("a") as f:
        f.write('{"key": "cut sh')  # the line being written when it was killed
    seen = []
    records = run_records(CONFIGS, workers=1, journal=journal, on_done=lambda r, restored: seen.append(restored))
    assert sorted(seen) == [False, False, True, True]  # two taken from the journal, two run
    assert shas(records) == shas(pool_records)
    lines = journal.path.read_text().splitlines()
    # The cut line is gone; the two new runs follow the two old ones, a line each.
    assert [json.loads(line)["key"] for line in lines] == [config_key(c) for c in CONFIGS]


def test_a_journal_line_that_is_not_the_last_must_be_whole(tmp_path):
    path = tmp_path / "j.jsonl"
    path.write_text('not json\n{"key": "k", "record": {}}\n')
    with pytest.raises(ConfigError, match="line 1"):
        Journal(path).finished({"k"})


def test_the_config_key_follows_every_field():
    assert config_key(BASE) == config_key(RunConfig(kp=1000.0, duration_s=0.1, settle_s=0.0))
    assert config_key(BASE) != config_key(BASE.replace(time_term=True))
    assert config_key(BASE) != config_key(BASE.replace(profile="nominal"))


@pytest.mark.parametrize("text", ["local:0", "local:x", "local:", "8786", "http://h:8786", "tcp://h", "tcp://:1"])
def test_a_bad_cluster_is_refused_with_what_was_expected(text):
    with pytest.raises(ConfigError, match="expected local:N"):
        parse_cluster(text)


def test_cluster_specs():
    assert parse_cluster("local:2") == ClusterSpec(local_workers=2)
    assert parse_cluster("tcp://10.0.0.5:8786") == ClusterSpec(address="tcp://10.0.0.5:8786")


def test_an_unreachable_scheduler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr("vhfi.dynamics.inprocess.dispatch.CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(ConfigError, match="no Dask scheduler answered"):
        run_records(CONFIGS[:1], cluster=parse_cluster("tcp://127.0.0.1:9"))


def test_a_local_cluster_gives_the_pools_records_and_loses_no_run_when_a_worker_dies(pool_records):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            client.wait_for_workers(2)
            lost = []

            def kill_a_busy_worker_once(record, restored):
                if lost:
                    return
                pids = client.run(os.getpid)
                busy = {addr: keys for addr, keys in client.processing().items() if keys}
                if busy:  # after the first result, the other runs are queued or running
                    addr, keys = sorted(busy.items())[0]
                    os.kill(pids[addr], signal.SIGKILL)
                    lost.extend(keys)

            records = run_records(CONFIGS, client=client, on_done=kill_a_busy_worker_once)
    assert lost, "no worker held a run when the first one finished"
    assert shas(records) == shas(pool_records)  # the killed worker's runs were redone, with the same bits


def test_a_local_cluster_of_one_worker_is_started_for_the_sweep_and_gives_the_same_record(pool_records):
    pytest.importorskip("distributed")
    records = run_records(CONFIGS[:1], cluster=parse_cluster("local:1"))
    assert shas(records) == shas(pool_records[:1])


def test_a_complete_last_line_without_its_newline_counts_as_cut(pool_records, tmp_path):
    journal = Journal(tmp_path / "j.jsonl")
    journal.path.write_text(json.dumps({"key": config_key(CONFIGS[0]), "record": pool_records[0]}))
    assert journal.finished({config_key(CONFIGS[0])}) == {}  # redone: it may be an entry's first half
    journal.append(config_key(CONFIGS[1]), pool_records[1])
    assert list(journal.finished({config_key(c) for c in CONFIGS})) == [config_key(CONFIGS[1])]


def test_the_config_key_follows_the_files_a_run_reads(tmp_path):
    policy = tmp_path / "policy"
    policy.mkdir()
    (policy / "weights.npz").write_bytes(b"one")
    cfg = BASE.replace(policy_path=str(policy))  # RunConfig checks a policy only for the rl controller
    before = config_key(cfg)
    (policy / "weights.npz").write_bytes(b"two")
    assert config_key(cfg) != before
