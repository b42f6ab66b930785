"""Cut logs: info on a cut file, recover at random cut points, garbage input."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.record.conftest import ToyLog
from tiltd import names
from tiltd.errors import RecordError
from tiltd.record.info import log_info
from tiltd.record.reader import read_log
from tiltd.record.recover import recover


def test_cut_logs_recover_to_a_valid_prefix(toy_log: ToyLog, tmp_path: Path) -> None:
    src = toy_log("whole", n_ticks=800, chunk_size=8192)
    data = src.read_bytes()
    original = read_log(src).messages
    rng = random.Random(7)
    cuts = sorted(rng.sample(range(len(data)), 16)) + [len(data) - 1, 8, 0]
    kept_before = -1
    for cut in sorted(cuts):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        out = tmp_path / f"rec{cut}.mcap"
        if cut < 8:
            with pytest.raises(RecordError, match="not an MCAP file"):
                recover(cut_path, out)
            continue
        result = recover(cut_path, out)
        assert not result.was_complete and result.error
        # the output opens in the seeking reader, which refuses cut files
        with open(out, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None
            n = sum(1 for _ in reader.iter_messages())
        assert n == result.messages == summary.statistics.message_count
        recovered = read_log(out)
        assert recovered.complete
        # what survived is exactly the beginning of the original, in order
        assert recovered.messages == original[: len(recovered.messages)]
        assert len(recovered.messages) >= kept_before
        kept_before = len(recovered.messages)
        cut_info = log_info(cut_path)
        assert not cut_info.complete and cut_info.messages == result.messages
    # the cut just before the end loses only summary data, not messages
    assert kept_before == len(original)


def test_recover_keeps_metadata_and_attachments(toy_log: ToyLog, tmp_path: Path) -> None:
    src = toy_log("meta", n_ticks=400, chunk_size=4096)
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "out.mcap"
    result = recover(cut, out)
    log = read_log(out)
    assert result.metadata >= 2 and result.attachments == 1
    assert log.metadata["tiltd.controller"] == {"factory": "toy"}
    assert log.attachments["config.toml"].startswith(b"[robot]")
    assert log.topic(names.TOPIC_TICK)


def test_recover_of_a_complete_file_says_so(toy_log: ToyLog, tmp_path: Path) -> None:
    src = toy_log("ok", n_ticks=200)
    result = recover(src, tmp_path / "copy.mcap")
    assert result.was_complete and result.error == ""
    assert read_log(tmp_path / "copy.mcap").messages == read_log(src).messages


def test_garbage_and_missing_inputs_raise(toy_log: ToyLog, tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(RecordError, match="not an MCAP file"):
        recover(junk, tmp_path / "o.mcap")
    with pytest.raises(RecordError, match="not an MCAP file"):
        log_info(junk)
    with pytest.raises(RecordError, match="no such file"):
        recover(tmp_path / "missing.mcap", tmp_path / "o.mcap")
    good = toy_log("good", n_ticks=10)
    with pytest.raises(RecordError, match="must not be the input"):
        recover(good, good)
