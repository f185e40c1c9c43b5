"""One run at a time per output folder (``folder_lock``): a second run stops at once, naming the
first, and a killed run leaves no lock behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from lerobot_graph_transporter.folder_lock import LOCK_FILE, FolderInUse, hold_folder


def test_a_second_hold_of_a_held_folder_stops_and_names_the_first(tmp_path):
    folder = tmp_path / "out"
    with hold_folder(folder, "reproduce"):
        assert (folder / LOCK_FILE).read_text() == f"graph-transporter reproduce (pid {os.getpid()})\n"
        with pytest.raises(
            FolderInUse, match=rf"in use by graph-transporter reproduce \(pid {os.getpid()}\)"
        ):
            with hold_folder(folder, "reproduce"):
                pytest.fail("entered a held folder")
    with hold_folder(folder, "generate"):  # released on leaving the block
        assert "generate" in (folder / LOCK_FILE).read_text()


def test_a_hold_that_ends_removes_its_lock_and_the_folder_it_made_if_still_empty(tmp_path):
    new = tmp_path / "new"
    with pytest.raises(ValueError, match="bad flag"):
        with hold_folder(new, "evaluate"):
            raise ValueError("bad flag")  # refused after the folder was made: nothing left
    assert not new.exists()
    with hold_folder(new, "evaluate"):
        (new / "summary.json").write_text("{}")
    assert sorted(p.name for p in new.iterdir()) == ["summary.json"]
    with hold_folder(tmp_path, "evaluate"):  # a folder that was there stays, empty or not
        pass
    assert tmp_path.is_dir()


def test_a_waiter_on_a_lock_its_holder_removed_locks_the_new_file(tmp_path, monkeypatch):
    """Without the check, the waiter would hold a removed file while a third run locks a new one."""
    import threading

    from lerobot_graph_transporter import folder_lock

    folder = tmp_path / "cache"
    waiting, inside = threading.Event(), []
    monkeypatch.setattr(folder_lock, "print", lambda *args, **kwargs: waiting.set(), raising=False)

    def waiter() -> None:
        with hold_folder(folder, "imitation", wait_for="the cache"):
            lock = folder / LOCK_FILE
            inside.append((lock.read_text(), os.path.exists(lock)))
            with pytest.raises(FolderInUse):  # a third run is refused: the waiter holds the file there
                with hold_folder(folder, "imitation"):
                    pass

    with hold_folder(folder, "imitation"):
        thread = threading.Thread(target=waiter)
        thread.start()
        assert waiting.wait(timeout=60)
    thread.join(timeout=60)
    assert inside == [(f"graph-transporter imitation (pid {os.getpid()})\n", True)]
    assert not folder.exists()  # made by the first hold, empty at the end


def test_a_folder_removed_just_before_its_lock_is_opened_is_made_again(tmp_path, monkeypatch):
    """A holder that ended may remove the empty folder between a newcomer's look and its open."""
    from lerobot_graph_transporter import folder_lock

    folder, opened = tmp_path / "out", []
    folder.mkdir()

    def open_after_the_folder_went(path, mode):
        if not opened:
            folder.rmdir()
        opened.append(path)
        return open(path, mode)

    monkeypatch.setattr(folder_lock, "open", open_after_the_folder_went, raising=False)
    with hold_folder(folder, "evaluate"):
        assert (folder / LOCK_FILE).read_text().startswith("graph-transporter evaluate")
    assert len(opened) == 2 and not folder.exists()  # made again here, so removed again, empty


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    folder = tmp_path / "out"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
                import sys, time
                from lerobot_graph_transporter.folder_lock import hold_folder
                with hold_folder({str(folder)!r}, "reproduce"):
                    print("held", flush=True)
                    time.sleep(600)
            """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderInUse, match=f"pid {holder.pid}"):
            with hold_folder(folder, "reproduce"):
                pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    with hold_folder(folder, "reproduce"):  # the kill released it
        pass


def test_generate_and_reproduce_refuse_a_folder_another_run_is_writing(tmp_path, capsys):
    from lerobot_graph_transporter.cli import main
    from lerobot_graph_transporter.demonstrations.generate import generate, staging_dir
    from lerobot_graph_transporter.demonstrations.plan import GenerationPlan

    root = tmp_path / "data"
    with hold_folder(staging_dir(root), "generate"):
        with pytest.raises(FolderInUse):
            generate(root, "local/x", GenerationPlan(tasks_per_object=2, seed=0), progress=False)
    assert not (staging_dir(root) / "plan.json").exists() and not root.exists()  # nothing written

    out = tmp_path / "reproduce"
    with hold_folder(out, "reproduce"):
        assert main(["reproduce", "--preset", "demo", "--output-dir", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"graph-transporter reproduce: error: {out} is in use by graph-transporter reproduce" in err
    assert not out.exists()  # nothing started: the holder's lock and its empty folder went with it


def test_evaluate_refuses_a_measurement_another_run_is_making(tmp_path, trained, capsys):
    from lerobot_graph_transporter.cli import main

    ckpt = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "eval"
    args = ["evaluate", "--policy.path", str(ckpt), "--output-dir", str(out), "--no-imitation"]
    lock = ".graph_transporter_evaluate.lock"  # the default setting's: summary.json, eval/
    with hold_folder(out, "evaluate of summary.json", lock):
        assert main([*args, "--eval-episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{out} is in use by graph-transporter evaluate of summary.json" in err
    assert not out.exists()  # nothing started: the holder's lock and its empty folder went with it


def test_two_measurements_of_one_imitation_cache_make_it_once(tmp_path, monkeypatch):
    """Two ``evaluate`` settings that differ in goal shapes alone share one imitation cache: the
    second to come waits (saying so) for the first's measurement and reads it, rather than making
    the same measurement beside it."""
    import threading

    from lerobot_graph_transporter.evaluation import checkpoint

    measured, second_waits = [], threading.Event()

    def fake_frame_errors(*args, **kwargs):
        measured.append(threading.current_thread().name)
        assert second_waits.wait(timeout=120), "the second measurement never waited"
        return {"rope": {"e_pick": 0.25, "e_place": 0.5}}

    class Stderr:  # the waiting message is what tells this test the second one is blocked
        def write(self, text: str) -> int:
            if "waiting for another run making the imitation cache" in text:
                second_waits.set()
            return len(text)

        def flush(self) -> None:
            pass

    monkeypatch.setattr(checkpoint, "frame_errors", fake_frame_errors)
    monkeypatch.setattr(checkpoint, "imitation_means", lambda per_frame: per_frame)
    monkeypatch.setattr(sys, "stderr", Stderr())
    cache, results = tmp_path / "evaluate" / "imitation_test.json", {}

    def measure(name: str) -> None:
        results[name] = checkpoint.imitation_errors(
            tmp_path / "ckpt", tmp_path / "data", "test/data", cache, progress=False
        )

    first = threading.Thread(target=measure, args=("first",), name="first")
    first.start()
    while not measured:  # the first holds the cache's lock, measuring
        first.join(timeout=0.01)
    second = threading.Thread(target=measure, args=("second",), name="second")
    second.start()
    for thread in (first, second):
        thread.join(timeout=120)
    assert measured == ["first"]
    assert results["first"] == results["second"] == {"rope": {"e_pick": 0.25, "e_place": 0.5}}
    assert second_waits.is_set()
