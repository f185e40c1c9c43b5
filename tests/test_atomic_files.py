"""Files written whole or not at all (imitation caches, summaries, stage times)."""

from __future__ import annotations

import json
import threading

import pytest

from lerobot_graph_transporter.atomic_files import write_text_atomically


def test_a_failed_write_leaves_the_earlier_file_and_no_partial_one(tmp_path):
    path = tmp_path / "imitation_test.json"
    write_text_atomically(path, '{"rope": 1}')
    assert json.loads(path.read_text()) == {"rope": 1}
    with pytest.raises(TypeError):
        write_text_atomically(path, b"not text")  # fails inside the write, after the temp file exists
    assert json.loads(path.read_text()) == {"rope": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["imitation_test.json"]


def test_a_write_into_a_missing_folder_names_the_file_asked_for(tmp_path):
    path = tmp_path / "missing" / "errors.json"
    with pytest.raises(FileNotFoundError) as failed:
        write_text_atomically(path, "{}")
    assert failed.value.filename == str(path) and "partial" not in str(failed.value)
    assert list(tmp_path.iterdir()) == []


def test_the_file_gets_the_permissions_a_plain_write_gives(tmp_path):
    plain, whole = tmp_path / "plain.json", tmp_path / "whole.json"
    plain.write_text("{}")
    write_text_atomically(whole, "{}")
    assert whole.stat().st_mode == plain.stat().st_mode


def _read_while_written(path, write, rounds=60):
    """What a reader finds while two writers rewrite ``path`` with large JSON over and over."""
    texts = [json.dumps({"frames": [[i, i / 7]] * 40_000}) for i in (1, 2)]
    write(path, texts[0])
    done = threading.Event()
    found = []

    def writer(text):
        for _ in range(rounds):
            write(path, text)

    def reader():
        while not done.is_set():
            found.append(path.read_text())

    readers = [threading.Thread(target=reader)]
    writers = [threading.Thread(target=writer, args=(t,)) for t in texts]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join()
    done.set()
    readers[0].join()
    return found, texts


def test_readers_see_one_whole_file_or_the_other_while_two_writers_race(tmp_path):
    found, texts = _read_while_written(tmp_path / "shared.json", write_text_atomically)
    assert found and all(text in texts for text in found)
    assert not list(tmp_path.glob("*.partial"))


def test_the_race_does_show_half_files_with_a_plain_write(tmp_path):
    """The check above can fail: the same race with ``Path.write_text`` lets readers see a
    truncated file."""
    found, texts = _read_while_written(tmp_path / "shared.json", lambda p, t: p.write_text(t))
    assert any(text not in texts for text in found)
