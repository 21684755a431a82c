"""Following recordings that are still being written (issue 23): a file grown by appends is
read on from where the last reading stopped, only the new bytes, and what it says equals a
fresh read of the whole file, through a cut record, a rewrite in place, a replacement and a
deletion; the server's listing (:class:`server.replay.recording_list.RecordingIndex`) reads
a file again only when it changed."""

from __future__ import annotations

import io
import json
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import IndexType, Writer

from recordings import RecordingError, follow, info, reader
from server.replay.recording_list import RecordingIndex

#: What the reader may read besides the new bytes: those where the last reading stopped,
#: compared, and the header of a record not yet whole.
SLACK = 64


def _pieces(seed: int = 0, chunks: int = 30, indexes: bool = True) -> list[bytes]:
    """An unfinished recording's bytes as its writer makes them durable: the magic and
    header, then one piece per chunk closed (the chunk and, with ``indexes``, its message
    indexes; metadata with the second), and last the summary and footer of a finished
    file."""
    out = io.BytesIO()
    kinds = IndexType.ALL if indexes else IndexType.ALL & ~IndexType.MESSAGE
    writer = Writer(out, index_types=kinds)  # zstd chunks, as the recorder writes them
    writer.start(profile="cm4rasse", library="test")
    schema = writer.register_schema("cm4rasse.Scalars", "jsonschema", b"{}")
    channels = [writer.register_channel(t, "json", schema) for t in ("/state", "/wrench")]
    rng = np.random.default_rng(seed)
    ends = [out.tell()]
    for i in range(chunks):
        if i == 1:
            writer.add_metadata("session", {"kind": "live", "task": "peg"})
        for j in range(120):
            ns = (seed + 1) * 10**9 + (i * 120 + j) * 8_333_333
            data = json.dumps({"values": rng.random(12).tolist()}).encode()
            writer.add_message(channels[j % 2], ns, data, ns)
        writer.flush()
        ends.append(out.tell())
    writer.finish()
    data = out.getvalue()
    return [data[a:b] for a, b in zip([0, *ends], [*ends, len(data)], strict=True)]


@pytest.fixture
def bytes_read(monkeypatch) -> list[int]:
    """``[n]``: how many bytes the reader has read from files (a test resets it)."""
    count = [0]

    class Counted(io.FileIO):
        def readinto(self, buffer) -> int | None:
            n = super().readinto(buffer)
            count[0] += n or 0
            return n

    def counted_open(path, mode="rb", buffering=-1):
        assert (mode, buffering) == ("rb", 0)
        return Counted(path, "r")

    monkeypatch.setattr(reader, "open", counted_open, raising=False)
    return count


def _append(path: Path, data: bytes) -> None:
    with open(path, "ab") as f:
        f.write(data)


@pytest.mark.parametrize("indexes", [True, False], ids=["indexed", "no message indexes"])
def test_a_growing_file_is_read_on_reading_only_the_new_bytes(
    tmp_path, bytes_read, indexes
) -> None:
    """What the chunks' indexes count equals what their records hold (a file without them)."""
    path, pieces = tmp_path / "live.mcap", _pieces(indexes=indexes)
    path.write_bytes(pieces[0])
    reading = follow(path)
    assert reading.info.state == "open" and not reading.info.counts
    for piece in pieces[1:]:
        _append(path, piece)
        bytes_read[0] = 0
        reading = follow(path, reading)
        assert bytes_read[0] <= len(piece) + SLACK
        assert reading.info == follow(path).info  # a fresh read of the whole file
    assert path.stat().st_size > 20 * SLACK  # so that reading only the new bytes shows
    assert reading.info.complete and reading.info == info(path)  # info: from the summary
    assert reading.info.counts == {"/state": 1800, "/wrench": 1800}
    assert reading.info.metadata["session"] == {"kind": "live", "task": "peg"}


def test_a_file_cut_inside_a_record_is_truncated_until_the_record_is_whole(tmp_path) -> None:
    path, pieces = tmp_path / "live.mcap", _pieces()
    path.write_bytes(b"".join(pieces[:3]))
    reading = follow(path)
    m, piece = sum(reading.info.counts.values()), pieces[3]  # a chunk and its two indexes
    chunk = 9 + int.from_bytes(piece[1:9], "little")
    steps = [  # (bytes of the piece written, state, messages counted)
        (5, "truncated", m),  # inside the chunk's record header
        (len(piece) // 2, "truncated", m),  # inside the chunk
        (chunk, "open", m + 120),  # the chunk whole, its indexes not yet written: read
        (chunk + 10, "truncated", m + 120),  # inside its first index
        (len(piece), "open", m + 120),  # its indexes, not counted twice
    ]
    written = 0
    for upto, state, messages in steps:
        _append(path, piece[written:upto])
        written = upto
        reading = follow(path, reading)
        assert (reading.info.state, sum(reading.info.counts.values())) == (state, messages)
        assert reading.info == follow(path).info


def test_a_chunk_whose_indexes_are_partly_written_counts_each_message_once(tmp_path) -> None:
    path, pieces = tmp_path / "live.mcap", _pieces()
    path.write_bytes(b"".join(pieces[:3]))
    reading = follow(path)
    m, piece = sum(reading.info.counts.values()), pieces[3]  # a chunk, indexes of 60 and 60
    chunk = 9 + int.from_bytes(piece[1:9], "little")
    first = chunk + 9 + int.from_bytes(piece[chunk + 1 : chunk + 9], "little")
    written = 0
    for upto, messages in ((first, m + 60), (len(piece), m + 120)):
        _append(path, piece[written:upto])
        written = upto
        reading = follow(path, reading)
        assert (reading.info.state, sum(reading.info.counts.values())) == ("open", messages)
        assert reading.info == follow(path).info


@pytest.mark.parametrize("how", ["shrunk", "rewritten in place", "replaced"])
def test_a_file_that_is_not_the_one_read_is_read_afresh(tmp_path, how) -> None:
    path, ours, other = tmp_path / "live.mcap", _pieces(0), _pieces(1)
    path.write_bytes(b"".join(ours[:6]))
    reading = follow(path)
    if how == "shrunk":
        path.write_bytes(b"".join(ours[:3]))
    elif how == "rewritten in place":  # as cp over it does: same inode, larger than before
        with open(path, "r+b") as f:
            f.write(b"".join(other[:9]))
    else:
        (tmp_path / "new").write_bytes(b"".join(other[:9]))
        os.replace(tmp_path / "new", path)
    reading = follow(path, reading)
    assert reading.info == follow(path).info
    assert sum(reading.info.counts.values()) == (240 if how == "shrunk" else 960)


def test_a_deleted_file_is_an_error(tmp_path) -> None:
    path = tmp_path / "live.mcap"
    path.write_bytes(b"".join(_pieces()[:3]))
    reading = follow(path)
    path.unlink()
    with pytest.raises(RecordingError, match="No such file"):
        follow(path, reading)


def test_the_listing_reads_a_file_again_only_when_it_changed(tmp_path, bytes_read) -> None:
    pieces = _pieces()
    (tmp_path / "recordings").mkdir()
    live, bogus = tmp_path / "recordings" / "live.mcap", tmp_path / "x.mcap"
    live.write_bytes(b"".join(pieces[:2]))
    bogus.write_bytes(b"not an mcap file")
    index = RecordingIndex(tmp_path)
    first = index.rows()
    bytes_read[0] = 0
    assert index.rows() == first and bytes_read[0] == 0  # nothing changed: nothing read
    for piece in pieces[2:6]:
        _append(live, piece)
        bytes_read[0] = 0
        rows = index.rows()
        assert bytes_read[0] <= len(piece) + SLACK
        assert rows == RecordingIndex(tmp_path).rows()  # a fresh listing's
    by_path = {r.path: r for r in rows}
    assert by_path["recordings/live.mcap"].state == "open"
    assert by_path["recordings/live.mcap"].messages == 600
    assert by_path["recordings/live.mcap"].duration == pytest.approx(599 * 8_333_333e-9)
    assert by_path["x.mcap"].state == "unreadable" and "not an MCAP" in by_path["x.mcap"].error
    live.unlink()
    assert [r.path for r in index.rows()] == ["x.mcap"]


def test_listings_at_once_while_the_file_grows_agree_with_a_fresh_one(tmp_path) -> None:
    pieces, live = _pieces(), tmp_path / "live.mcap"
    live.write_bytes(pieces[0])
    index = RecordingIndex(tmp_path)
    with ThreadPoolExecutor(8) as pool:
        listings = [pool.submit(index.rows) for _ in range(40)]
        for piece in pieces[1:-1]:
            _append(live, piece)
        rows = [f.result() for f in listings]
    assert all(r[0].state in ("open", "truncated") for r in rows)
    assert index.rows() == RecordingIndex(tmp_path).rows()
    assert index.rows()[0].messages == 3600


def test_a_channel_defined_in_a_chunk_counted_by_its_indexes_is_found(tmp_path) -> None:
    """Its messages come in a later chunk than its definition, which was not read: every
    chunk is then counted from its records."""
    out = io.BytesIO()
    writer = Writer(out)
    writer.start(profile="cm4rasse", library="test")
    schema = writer.register_schema("cm4rasse.Scalars", "jsonschema", b"{}")
    early = writer.register_channel("/early", "json", schema)
    writer.add_message(early, 0, b"{}", 0)
    writer.flush()  # chunk 0: defines /early, read to find it
    late = writer.register_channel("/late", "json", schema)
    writer.add_message(early, 10**9, b"{}", 10**9)
    writer.flush()  # chunk 1: defines /late, counted by its indexes (on /early)
    writer.add_message(late, 2 * 10**9, b"{}", 2 * 10**9)
    writer.flush()  # chunk 2: /late's message
    unfinished = out.getvalue()
    writer.finish()
    path = tmp_path / "a.mcap"
    path.write_bytes(unfinished)
    got = follow(path).info
    path.write_bytes(out.getvalue())
    assert got.state == "open" and got.counts == info(path).counts == {"/early": 2, "/late": 1}
    assert (got.start, got.end) == (0.0, 2.0)


def test_the_listing_skips_what_leads_out_of_the_workspace(tmp_path) -> None:
    home, outside = tmp_path / "home", tmp_path / "outside"
    (home / "recordings").mkdir(parents=True)
    outside.mkdir()
    (outside / "x.mcap").write_bytes(b"".join(_pieces()[:2]))
    (home / "recordings" / "in.mcap").write_bytes(b"".join(_pieces()[:2]))
    (home / "out.mcap").symlink_to(outside / "x.mcap")  # a link out: skipped
    (home / "dir").symlink_to(outside, target_is_directory=True)  # not followed
    (home / "again.mcap").symlink_to(home / "recordings" / "in.mcap")  # the same file
    (home / "folder.mcap").mkdir()
    assert [r.path for r in RecordingIndex(home).rows()] == ["recordings/in.mcap"]


def test_the_listing_sees_files_come_and_go_in_the_folders_it_knows(tmp_path) -> None:
    data, recordings = b"".join(_pieces()[:2]), tmp_path / "recordings"
    recordings.mkdir()
    index = RecordingIndex(tmp_path)

    def listed() -> set[str]:
        return {r.path for r in index.rows()}

    assert listed() == set()
    (recordings / "a.mcap").write_bytes(data)
    (tmp_path / "new" / "deep").mkdir(parents=True)
    (tmp_path / "new" / "deep" / "b.mcap").write_bytes(data)
    assert listed() == {"recordings/a.mcap", "new/deep/b.mcap"}
    # A file added in the same tick of a coarse clock as the folder's last change: its mtime
    # as it was. A folder changed that recently is read again anyway.
    before = recordings.stat().st_mtime_ns
    (recordings / "c.mcap").write_bytes(data)
    os.utime(recordings, ns=(before, before))
    assert listed() == {"recordings/a.mcap", "recordings/c.mcap", "new/deep/b.mcap"}
    (recordings / "a.mcap").unlink()
    shutil.rmtree(tmp_path / "new")
    assert listed() == {"recordings/c.mcap"}


def _settled(path: Path, age_s: float = 60.0) -> None:
    """``path``'s mtime moved ``age_s`` into the past, as a file finished a while ago."""
    past = os.stat(path).st_mtime - age_s
    os.utime(path, (past, past))


def test_finished_files_in_unchanged_folders_cost_no_stat_but_in_turns(
    tmp_path, monkeypatch
) -> None:
    """100 finished recordings: after the first listing each costs no stat of its own but
    one in every ``RECHECK_EVERY`` listings; a file added, rewritten by cm4rasse's writer (a
    new file) or rewritten in place by another program is listed as it is: at once, at once,
    within ``RECHECK_EVERY`` listings."""
    from recordings import McapRecorder
    from server.replay import recording_list

    done = b"".join(_pieces())
    folder = tmp_path / "recordings" / "eval"
    folder.mkdir(parents=True)
    for i in range(100):
        (folder / f"t{i:03d}.mcap").write_bytes(done)
        _settled(folder / f"t{i:03d}.mcap")
    _settled(folder)
    index = RecordingIndex(tmp_path)
    assert len(index.rows()) == 100
    stats = []
    real_stat = os.stat
    monkeypatch.setattr(
        recording_list.os, "stat", lambda p, *a, **k: stats.append(p) or real_stat(p, *a, **k)
    )
    for _ in range(recording_list.RECHECK_EVERY):
        stats.clear()
        assert len(index.rows()) == 100
        files = [p for p in stats if str(p).endswith(".mcap")]
        assert len(files) <= 30  # ~100/16, not 100
    monkeypatch.setattr(recording_list.os, "stat", real_stat)
    with McapRecorder(folder / "t000.mcap") as rec:  # cm4rasse's writer: a new file
        rec.metadata("session", {"kind": "evaluate", "outcome": "success"})
    rows = {r.path: r for r in index.rows()}
    assert rows["recordings/eval/t000.mcap"].outcome == "success"  # seen at once
    with (folder / "t001.mcap").open("r+b") as f:  # another program, in place
        f.truncate(len(done) // 2)
    _settled(folder)  # its folder as it was
    seen = [index.rows() for _ in range(recording_list.RECHECK_EVERY)]
    states = [{r.path: r.state for r in rows}["recordings/eval/t001.mcap"] for rows in seen]
    assert states[-1] in ("truncated", "open"), states  # looked at again in its turn
