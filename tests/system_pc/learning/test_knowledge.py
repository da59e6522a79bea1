"""The knowledge base: round trip, documented schema, atomic saves under SIGKILL, bad files."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from system_pc.errors import KnowledgeError
from system_pc.learning.agent import Agent, AgentConfig
from system_pc.learning.agent_knowledge import agent_snapshot, restore_agent
from system_pc.learning.checkpoint import Checkpointer
from system_pc.learning.knowledge import KnowledgeSnapshot, load_knowledge, save_knowledge
from system_pc.learning.knowledge_store import APPLICATION_ID, SCHEMA_VERSION
from system_pc.learning.smoothness import SmoothnessConfig, SmoothnessTracker
from system_pc.learning.transfer import load_for_transfer, transfer_knowledge

READY_TIMEOUT_S = 60.0


def make_snapshot(n: int = 7, dim: int = 5, seed: int = 3) -> KnowledgeSnapshot:
    g = np.random.default_rng(seed)
    return KnowledgeSnapshot(
        q=g.normal(size=(n, 11)),
        counts=g.integers(0, 100, size=(n, 11)),
        situations=g.normal(size=(n, dim)).astype(np.float32),
        situation_actions=g.integers(-1, 11, size=n).astype(np.int16),
        arrays={
            "marks/position_counts": g.integers(0, 9, size=(4, 6)).astype(np.uint32),
            "marks/prior": g.random((3, 2)).astype(np.float32),
            "flags": np.array([True, False]),
            "scalar": np.array(2.5),
        },
        config={"agent": {"alpha": 0.1}, "track": "oval", "nested": [1, 2, {"x": None}]},
        seed=2**40 + 7,
        metadata={"vehicle": "van", "note": "ünïcode ok"},
        history={
            "tderr": np.column_stack([np.arange(5), g.normal(size=5)]),
            "smoothness": np.array([[0, 0.0], [100, 1.5], [200, np.nan]]),
        },
        visits=g.integers(0, 1000, size=n),
    )


def assert_same(a: KnowledgeSnapshot, b: KnowledgeSnapshot) -> None:
    assert np.array_equal(a.q, b.q) and a.q.dtype == b.q.dtype == np.float64
    assert np.array_equal(a.counts, b.counts) and b.counts.dtype == np.int64
    assert np.array_equal(a.situations, b.situations) and b.situations.dtype == np.float32
    assert np.array_equal(a.situation_actions, b.situation_actions)
    assert b.situation_actions.dtype == np.int16
    assert np.array_equal(a.visits, b.visits)
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        assert a.arrays[k].dtype == b.arrays[k].dtype and a.arrays[k].shape == b.arrays[k].shape
        assert np.array_equal(a.arrays[k], b.arrays[k])
    assert a.history.keys() == b.history.keys()
    for k in a.history:
        assert np.array_equal(a.history[k], b.history[k], equal_nan=True)
    assert a.config == b.config and a.seed == b.seed and a.metadata == b.metadata


# ---------------------------------------------------------------- round trip and schema


def test_round_trip(tmp_path: Path) -> None:
    snap = make_snapshot()
    path = tmp_path / "kb.db"
    save_knowledge(path, snap)
    back = load_knowledge(path)
    assert_same(snap, back)
    assert back.vehicle == "van" and back.n_states == 7 and back.situation_dim == 5
    assert back.created_utc and back.updated_utc
    # a second save keeps the creation time and stamps a new update time
    save_knowledge(path, snap)
    again = load_knowledge(path)
    assert again.created_utc == back.created_utc
    assert again.updated_utc is not None and again.updated_utc >= back.updated_utc
    assert [p.name for p in tmp_path.iterdir()] == ["kb.db"]  # no temp files left


def test_round_trip_minimal_and_empty(tmp_path: Path) -> None:
    snap = KnowledgeSnapshot(q=np.zeros((3, 2)), counts=np.zeros((3, 2), np.int64))
    assert snap.situations.shape == (3, 0) and list(snap.situation_actions) == [-1, -1, -1]
    save_knowledge(tmp_path / "a.db", snap)
    assert_same(snap, load_knowledge(tmp_path / "a.db"))
    empty = KnowledgeSnapshot(q=np.zeros((0, 11)), counts=np.zeros((0, 11), np.int64))
    save_knowledge(tmp_path / "b.db", empty)
    back = load_knowledge(tmp_path / "b.db")
    assert back.n_states == 0 and back.n_actions == 11


def test_readable_with_sqlite3_through_the_documented_schema(tmp_path: Path) -> None:
    snap = make_snapshot()
    path = tmp_path / "kb.db"
    save_knowledge(path, snap)
    con = sqlite3.connect(path)
    try:
        assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        meta = dict(con.execute("SELECT key, value FROM meta"))
        assert meta["format"] == "rlsteer-knowledge" and meta["schema_version"] == "1"
        assert meta["vehicle"] == "van" and int(meta["seed"]) == 2**40 + 7
        assert json.loads(meta["config"])["track"] == "oval"
        assert int(meta["n_states"]) == 7 and int(meta["n_actions"]) == 11
        rows = con.execute(
            "SELECT action, q, count FROM qvalues WHERE situation_id = 3 ORDER BY action"
        ).fetchall()
        assert [r[0] for r in rows] == list(range(11))
        assert np.array_equal([r[1] for r in rows], snap.q[3])
        assert np.array_equal([r[2] for r in rows], snap.counts[3])
        acsd, action, visits = con.execute(
            "SELECT acsd, action, visits FROM situations WHERE id = 2"
        ).fetchone()
        assert np.array_equal(np.frombuffer(acsd, "<f4"), snap.situations[2])
        assert action == snap.situation_actions[2] and visits == snap.visits[2]
        dtype, shape, data = con.execute(
            "SELECT dtype, shape, data FROM arrays WHERE name = 'marks/position_counts'"
        ).fetchone()
        arr = np.frombuffer(data, np.dtype(dtype)).reshape(json.loads(shape))
        assert np.array_equal(arr, snap.arrays["marks/position_counts"])
        hist = con.execute(
            "SELECT step, value FROM history WHERE series = 'smoothness' ORDER BY idx"
        ).fetchall()
        assert hist == [(0, 0.0), (100, 1.5), (200, None)]
    finally:
        con.close()


@pytest.mark.skipif(shutil.which("sqlite3") is None, reason="no sqlite3 command-line tool")
def test_sqlite3_cli_shows_the_commented_schema_and_the_values(tmp_path: Path) -> None:
    snap = make_snapshot()
    path = tmp_path / "kb.db"
    save_knowledge(path, snap)
    before = path.read_bytes()

    def cli(*args: str) -> str:
        return subprocess.run(
            ["sqlite3", "-readonly", str(path), *args],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout

    schema = cli(".schema")
    for table in ("meta", "situations", "qvalues", "arrays", "history"):
        assert f"CREATE TABLE {table}" in schema
    assert "-- number of TD updates of this value" in schema
    value = cli("SELECT q FROM qvalues WHERE situation_id = 1 AND action = 2")
    assert float(value) == pytest.approx(snap.q[1, 2], rel=1e-13)
    assert cli("SELECT value FROM meta WHERE key = 'vehicle'").strip() == "van"
    assert path.read_bytes() == before


def test_snapshot_validation() -> None:
    q = np.zeros((2, 3))
    c = np.zeros((2, 3), np.int64)
    for kwargs, what in (
        ({"q": np.zeros(3), "counts": c}, "q"),
        ({"q": np.full((2, 3), np.nan), "counts": c}, "non-finite"),
        ({"q": q, "counts": np.zeros((2, 2), np.int64)}, "counts"),
        ({"q": q, "counts": c - 1}, "counts"),
        ({"q": q, "counts": c, "situations": np.zeros((3, 4))}, "situations"),
        ({"q": q, "counts": c, "situation_actions": np.zeros(5, np.int16)}, "situation_actions"),
        ({"q": q, "counts": c, "arrays": {"x": np.array(["a"])}}, "numeric"),
        ({"q": q, "counts": c, "metadata": {"x": object()}}, "metadata"),
        ({"q": q, "counts": c, "seed": 1.5}, "seed"),
        ({"q": q, "counts": c, "history": {"h": np.array([[0.5, 1.0]])}}, "steps"),
    ):
        with pytest.raises(ValueError, match=what):
            KnowledgeSnapshot(**kwargs)


# ---------------------------------------------------------------- bad files


def _valid_file(tmp_path: Path, name: str = "kb.db") -> Path:
    path = tmp_path / name
    save_knowledge(path, make_snapshot())
    return path


def _bad_files(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    p = tmp_path / "random.db"
    p.write_bytes(np.random.default_rng(0).bytes(5000))
    yield "not an SQLite file", p
    p = tmp_path / "empty.db"
    p.write_bytes(b"")
    yield "empty", p
    p = tmp_path / "text.db"
    p.write_text("hello, not a database\n")
    yield "not an SQLite file", p
    p = tmp_path / "foreign.db"
    con = sqlite3.connect(p)
    con.execute("CREATE TABLE meta (key TEXT, value TEXT)")
    con.execute("INSERT INTO meta VALUES ('format', 'rlsteer-knowledge')")
    con.commit()
    con.close()
    yield "not an rlsteer knowledge base", p
    good = _valid_file(tmp_path, "truncated.db")
    whole = good.read_bytes()
    good.write_bytes(whole[: len(whole) // 2])
    yield "truncated", good
    good = _valid_file(tmp_path, "header.db")
    header = bytearray(good.read_bytes())
    header[0:16] = b"\0" * 16
    good.write_bytes(bytes(header))
    yield "not an SQLite file", good
    # alter one stored Q-value in place: only the content checksum can notice
    snap = make_snapshot()
    q = snap.q.copy()
    q[4, 6] = 12345.678125
    path = tmp_path / "altered.db"
    save_knowledge(path, KnowledgeSnapshot(q=q, counts=snap.counts))
    raw = bytearray(path.read_bytes())
    needle = np.array([12345.678125], ">f8").tobytes()  # SQLite stores REAL big-endian
    at = raw.find(needle)
    assert at > 0
    raw[at : at + 8] = np.array([12345.5], ">f8").tobytes()
    path.write_bytes(bytes(raw))
    yield "checksum", path
    # a newer schema
    path = _valid_file(tmp_path, "newer.db")
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    yield "schema 99", path


def test_bad_files_give_a_clear_error_and_are_never_overwritten(tmp_path: Path) -> None:
    cases = list(_bad_files(tmp_path))
    assert len(cases) == 8
    for reason, path in cases:
        before = path.read_bytes()
        with pytest.raises(KnowledgeError, match=reason) as err:
            load_knowledge(path)
        assert str(path) in str(err.value)
        with pytest.raises(KnowledgeError, match="refusing to overwrite"):
            save_knowledge(path, make_snapshot())
        with pytest.raises(KnowledgeError, match="refusing to overwrite"):
            Checkpointer(path, make_snapshot).checkpoint()
        assert path.read_bytes() == before, reason
    # only an explicit force replaces them
    for _, path in cases:
        save_knowledge(path, make_snapshot(), force=True)
        assert_same(make_snapshot(), load_knowledge(path))


def test_missing_and_folder_paths(tmp_path: Path) -> None:
    with pytest.raises(KnowledgeError, match="no such"):
        load_knowledge(tmp_path / "nope.db")
    with pytest.raises(KnowledgeError, match="regular file"):
        load_knowledge(tmp_path)
    folder = tmp_path / "dir.db"
    folder.mkdir()
    with pytest.raises(KnowledgeError, match="folder"):
        save_knowledge(folder, make_snapshot(), force=True)
    with pytest.raises(KnowledgeError, match="does not exist"):
        save_knowledge(tmp_path / "missing" / "kb.db", make_snapshot())


# ---------------------------------------------------------------- atomicity under SIGKILL

SAVE_LOOP = textwrap.dedent(
    """
    import sys
    import numpy as np
    from system_pc.learning import knowledge_store
    from system_pc.learning.checkpoint import Checkpointer
    from system_pc.learning.knowledge import KnowledgeSnapshot

    path, start = sys.argv[1], int(sys.argv[2])
    n = 3000
    state = {"i": start}

    def snap():
        i = state["i"]
        return KnowledgeSnapshot(
            q=np.full((n, 11), float(i)),
            counts=np.full((n, 11), i, dtype=np.int64),
            situations=np.full((n, 8), i, dtype=np.float32),
            seed=i,
            metadata={"i": i},
        )

    original = knowledge_store.write_database

    def announced(tmp, stored):
        print("writing", stored.seed, flush=True)
        original(tmp, stored)

    knowledge_store.write_database = announced
    cp = Checkpointer(path, snap, every_actions=1)
    while True:
        cp.step()
        print("saved", state["i"], flush=True)
        state["i"] += 1
    """
)


def _check_consistent(path: Path) -> int:
    snap = load_knowledge(path)
    i = snap.seed
    assert snap.metadata == {"i": i}
    assert np.all(snap.q == float(i)) and np.all(snap.counts == i)
    assert np.all(snap.situations == i) and snap.n_states == 3000
    return i


def test_sigkill_during_save_leaves_the_previous_or_new_good_file(tmp_path: Path) -> None:
    path = tmp_path / "kb.db"
    rng = np.random.default_rng(1234)
    killed_mid_write = 0
    start = 0
    for attempt in range(8):
        proc = subprocess.Popen(
            [sys.executable, "-c", SAVE_LOOP, str(path), str(start)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout is not None
            last_saved = None
            # let it complete 1-3 saves, then kill it while it writes the next one
            target = int(rng.integers(1, 4))
            writes = 0
            for line in proc.stdout:
                word, num = line.split()
                if word == "saved":
                    last_saved = int(num)
                elif word == "writing":
                    writes += 1
                    if last_saved is not None and writes > target:
                        break
            else:
                pytest.fail(f"save loop ended early: {proc.stderr.read() if proc.stderr else ''}")
            # kill somewhere inside the write (it takes tens of ms): vary the moment
            delay_s = float(rng.uniform(0.0, 0.03))
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=delay_s)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()
        temps = [p for p in tmp_path.iterdir() if p.name != "kb.db"]
        if temps:
            killed_mid_write += 1
        assert last_saved is not None
        i = _check_consistent(path)
        assert i in (last_saved, last_saved + 1), (attempt, i, last_saved)
        start = i + 1
        if killed_mid_write >= 2 and attempt >= 3:
            break
    print("kills inside a write:", killed_mid_write, "of", attempt + 1)
    assert killed_mid_write >= 1, "no kill landed inside a write"
    # the orphaned temp files of the dead writers are removed by the next save
    save_knowledge(path, load_knowledge(path))
    assert [p.name for p in tmp_path.iterdir()] == ["kb.db"]


# ---------------------------------------------------------------- checkpoints and signals


def test_checkpointer_every_n_actions_and_on_demand(tmp_path: Path) -> None:
    path = tmp_path / "kb.db"
    agent = Agent(AgentConfig(epsilon=0.5), np.random.default_rng(0))
    cp = Checkpointer(path, lambda: agent_snapshot(agent, seed=0), every_actions=10)
    reward = None
    saves = []
    for t in range(35):
        agent.act(t % 4, reward)
        reward = 1.0
        if cp.step():
            saves.append(t + 1)
    assert saves == [10, 20, 30] and cp.n_saves == 3
    assert restore_agent(load_knowledge(path)).n_actions_taken == 30
    cp.checkpoint()
    assert restore_agent(load_knowledge(path)).n_actions_taken == 35 and cp.n_saves == 4
    # someone else replaced the file with a foreign one: the checkpointer re-validates
    path.unlink()
    path.write_text("foreign\n")
    with pytest.raises(KnowledgeError, match="refusing"):
        cp.checkpoint()
    assert path.read_text() == "foreign\n"
    with pytest.raises(ValueError):
        Checkpointer(path, lambda: agent_snapshot(agent, seed=0), every_actions=0)


SIGNAL_CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from system_pc.learning.agent import Agent, AgentConfig
    from system_pc.learning.agent_knowledge import agent_snapshot
    from system_pc.learning.checkpoint import Checkpointer

    agent = Agent(AgentConfig(epsilon=0.5), np.random.default_rng(0))
    cp = Checkpointer(sys.argv[1], lambda: agent_snapshot(agent, seed=0), every_actions=10**9)
    cp.install_signal_handlers()
    cp.checkpoint()  # 0 actions on disk
    reward = None
    t = 0
    while True:
        agent.act(t % 7, reward)
        reward = 0.5
        t += 1
        cp.step()
        if t == 100:
            print("ready", flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_checkpoints_then_exits(tmp_path: Path, sig: int) -> None:
    path = tmp_path / "kb.db"
    proc = subprocess.Popen(
        [sys.executable, "-c", SIGNAL_CHILD, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.strip() == "ready", proc.stderr.read() if proc.stderr else ""
        proc.send_signal(sig)
        code = proc.wait(timeout=READY_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
    assert code == 128 + sig
    agent = restore_agent(load_knowledge(path))
    # the periodic checkpoint never fired: only the signal handler can have saved this
    assert agent.n_actions_taken >= 100


def test_signal_handlers_are_opt_in_and_restored(tmp_path: Path) -> None:
    before = signal.getsignal(signal.SIGTERM)
    with Checkpointer(tmp_path / "kb.db", make_snapshot) as cp:
        assert signal.getsignal(signal.SIGTERM) is before  # nothing installed by default
        cp.install_signal_handlers()
        assert signal.getsignal(signal.SIGTERM) == cp._on_signal
    assert signal.getsignal(signal.SIGTERM) is before
    cp.uninstall_signal_handlers()  # twice is safe


# ---------------------------------------------------------------- agent bridge, resume, transfer


def _trained_agent(steps: int = 400, seed: int = 0) -> Agent:
    agent = Agent(AgentConfig(alpha=0.2, epsilon=0.3), np.random.default_rng(seed))
    reward = None
    for t in range(steps):
        a = agent.act(t % 9, reward)
        reward = -abs(a - 5) / 5.0
    return agent


def test_resume_restores_values_counters_trace_and_rng(tmp_path: Path) -> None:
    agent = _trained_agent()
    tracker = SmoothnessTracker(SmoothnessConfig(every_actions=50))
    tracker.record(400, agent.table.q, agent.table.counts)
    path = tmp_path / "kb.db"
    save_knowledge(path, agent_snapshot(agent, seed=5, smoothness=tracker, config={"run": 1}))
    snap = load_knowledge(path)
    assert snap.config["run"] == 1 and snap.config["agent"]["alpha"] == 0.2
    assert snap.history["smoothness"].shape == (1, 2)
    back = restore_agent(snap)
    assert back.config == agent.config
    assert np.array_equal(back.table.q, agent.table.q)
    assert np.array_equal(back.table.counts, agent.table.counts)
    assert back.counters() == agent.counters()
    assert np.array_equal(back.trace.values(), agent.trace.values())
    assert back.trace.total_abs == agent.trace.total_abs
    # the stored generator state continues the same random stream
    assert back.rng.random() == agent.rng.random()
    with pytest.raises(KnowledgeError, match="actions"):
        restore_agent(snap, config=AgentConfig(n_actions=5))


def test_agent_snapshot_pads_rows_for_new_situations() -> None:
    agent = Agent(AgentConfig(initial_q=0.5), np.random.default_rng(0), n_states=3)
    snap = agent_snapshot(agent, seed=0, situations=np.ones((5, 4)))
    assert snap.n_states == 5 and np.all(snap.q[3:] == 0.5) and snap.counts[3:].sum() == 0
    with pytest.raises(ValueError):
        agent_snapshot(agent, seed=0, situations=np.ones((2, 4)))


def test_transfer_to_another_vehicle_records_lineage(tmp_path: Path) -> None:
    src = tmp_path / "car.db"
    agent = _trained_agent()
    save_knowledge(src, agent_snapshot(agent, seed=1, vehicle="car"))
    t = load_for_transfer(src, "truck", reset_counts=True)
    assert t.vehicle == "truck" and t.counts.sum() == 0 and t.history == {}
    assert np.array_equal(t.q, agent.table.q)
    (entry,) = t.lineage
    assert entry["vehicle"] == "car" and entry["source"] == str(src)
    assert entry["total_updates"] == int(agent.table.counts.sum())
    dst = tmp_path / "truck.db"
    save_knowledge(dst, t)
    loaded = load_knowledge(dst)
    assert loaded.lineage == t.lineage and loaded.vehicle == "truck"
    # the truck starts from the car's values and learns on
    truck = restore_agent(loaded, np.random.default_rng(9))
    assert truck.n_actions_taken == 0 and truck.trace.count == 0
    truck.act(0, None)
    truck.act(1, 1.0)
    assert truck.n_updates == 1
    # a second transfer appends to the lineage
    t2 = transfer_knowledge(loaded, "bus")
    assert [e["vehicle"] for e in t2.lineage] == ["car", "truck"]
    with pytest.raises(ValueError):
        transfer_knowledge(loaded, "")
    assert src.exists() and load_knowledge(src).vehicle == "car"  # the source is untouched


def test_stale_temp_of_a_dead_process_is_removed(tmp_path: Path) -> None:
    path = _valid_file(tmp_path)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(timeout=30)
    stale = tmp_path / f".kb.db.{dead.pid}.abc123.tmp"
    stale.write_bytes(b"half written")
    live = tmp_path / f".kb.db.{os.getpid()}.zzz.tmp"
    live.write_bytes(b"ours")
    unrelated = tmp_path / ".other.db.1.x.tmp"
    unrelated.write_bytes(b"x")
    save_knowledge(path, make_snapshot())
    assert not stale.exists() and live.exists() and unrelated.exists()


@pytest.mark.parametrize("actions", [0, 1, 2])
def test_a_learner_saved_before_its_first_updates_loads_again(tmp_path: Path, actions: int) -> None:
    """Stopped within its first actions, a System-PC leaves empty learning curves: the file it
    writes must load (it used to fail its own content checksum)."""
    from simulator_pc.road import builtin_track
    from simulator_pc.simulation import Simulation
    from simulator_pc.vehicle import vehicle_preset
    from system_pc.learner import Learner, LearnerConfig

    learner = Learner(LearnerConfig.from_mapping({"seed": 4}))
    sim = Simulation(builtin_track("gentle"), vehicle_preset("compact"))
    sim.reset(np.random.default_rng(4))
    for i in range(actions):
        learner.step(sim.render(), episode_start=i == 0)
    path = tmp_path / "kb.db"
    save_knowledge(path, learner.snapshot())
    again = load_knowledge(path)
    assert again.counts.sum() == learner.agent.table.counts.sum() == max(0, actions - 1)
    save_knowledge(path, again)  # and round-trips once more
    assert load_knowledge(path).counts.sum() == again.counts.sum()


def test_files_written_with_empty_learning_curves_in_their_digest_still_load(
    tmp_path: Path,
) -> None:
    snap = make_snapshot()
    legacy = dataclasses.replace(snap)
    history = {k: v for k, v in snap.history.items() if k not in ("tderr", "smoothness")}
    object.__setattr__(
        legacy, "history", {**history, "tderr": np.zeros((0, 2)), "smoothness": np.zeros((0, 2))}
    )
    path = tmp_path / "legacy.db"
    save_knowledge(path, legacy)  # the digest covers two empty series that get no rows
    loaded = load_knowledge(path)
    np.testing.assert_array_equal(loaded.q, snap.q)
    # a value really altered is still caught
    with sqlite3.connect(path) as con:
        con.execute("UPDATE qvalues SET q = q + 1 WHERE situation_id = 0 AND action = 0")
    with pytest.raises(KnowledgeError, match="checksum"):
        load_knowledge(path)


@pytest.mark.parametrize(
    ("key", "text", "why"),
    [
        ("config", "[" * 200_000 + "]" * 200_000, "meta.config is nested deeper than 32"),
        ("config", '{"a": ' * 40 + "1" + "}" * 40, "meta.config is nested deeper than 32"),
        ("metadata", '"' + "x" * (2 << 20) + '"', "meta.metadata is 2,097,154 characters"),
        ("config", "[1, 2]", "meta.config is not a JSON dict"),
    ],
)
def test_crafted_meta_json_is_a_knowledge_error(
    tmp_path: Path, key: str, text: str, why: str
) -> None:
    path = tmp_path / "kb.db"
    save_knowledge(path, make_snapshot())
    with sqlite3.connect(path) as con:
        con.execute("UPDATE meta SET value = ? WHERE key = ?", (text, key))
    con.close()
    with pytest.raises(KnowledgeError, match=why):
        load_knowledge(path)


def test_a_crafted_array_shape_is_a_knowledge_error(tmp_path: Path) -> None:
    path = tmp_path / "kb.db"
    save_knowledge(path, make_snapshot())
    with sqlite3.connect(path) as con:
        con.execute("UPDATE arrays SET shape = ?", ("[" * 100_000 + "]" * 100_000,))
    con.close()
    with pytest.raises(KnowledgeError, match="shape is nested deeper than 32"):
        load_knowledge(path)
