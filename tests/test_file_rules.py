"""Files only where they belong: recordings only in the recordings directory, path files only
from the path directories, and one refusal whether or not a file exists."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from server.app.command_service import CommandApi
from server.config import FilesConfig, ServerConfig
from server.loop import ControlLoop

GOOD_PATH = {"points": [{"p_eye_mm": [0.0, 0.0, -5.0], "dir": [0.0, 0.0, -1.0]}] * 3}


@pytest.fixture
def dirs(tmp_path: Path) -> tuple[Path, Path, Path]:
    rec, paths, outside = tmp_path / "rec", tmp_path / "paths", tmp_path / "outside"
    for d in (rec, paths, outside):
        d.mkdir()
    return rec, paths, outside


def api(rec: Path, paths: Path) -> CommandApi:
    return CommandApi(FilesConfig(recordings_dir=str(rec), path_dirs=(str(paths),)))


def refusal(commands: CommandApi, name: str, args: dict) -> str:
    reply = commands.call(name, args).result(0)
    assert reply["ok"] is False, reply
    return str(reply["error"])


@pytest.mark.parametrize(
    "name",
    [
        "../x.mcap",
        "../../x.mcap",
        "/etc/passwd.mcap",
        "sub/x.mcap",
        ".hidden.mcap",
        "a..b.mcap",
        "x.mcap/../y.mcap",
    ],
)
def test_recording_names_outside_the_directory_are_refused(
    dirs: tuple[Path, Path, Path], name: str
) -> None:
    rec, paths, outside = dirs
    message = refusal(api(rec, paths), "record/start", {"path": name})
    assert "plain file name" in message
    assert list(rec.iterdir()) == [] and list(outside.iterdir()) == []
    assert not Path("/etc/passwd.mcap").exists()


def test_recordings_never_overwrite_nor_follow_a_symlink(dirs: tuple[Path, Path, Path]) -> None:
    rec, paths, outside = dirs
    commands = api(rec, paths)
    (rec / "taken.mcap").write_bytes(b"precious")
    assert "already exists" in refusal(commands, "record/start", {"path": "taken.mcap"})
    assert (rec / "taken.mcap").read_bytes() == b"precious"
    target = outside / "target.mcap"
    target.write_bytes(b"untouched")
    (rec / "link.mcap").symlink_to(target)
    (rec / "dangling.mcap").symlink_to(outside / "created.mcap")
    for name in ("link.mcap", "dangling.mcap"):
        assert "already exists" in refusal(commands, "record/start", {"path": name})
    assert target.read_bytes() == b"untouched" and not (outside / "created.mcap").exists()


def test_a_recording_lands_in_the_directory(dirs: tuple[Path, Path, Path]) -> None:
    rec, paths, _ = dirs
    loop = ControlLoop(ServerConfig(files=FilesConfig(str(rec), (str(paths),))))
    named = loop.commands.record_start("run-1.mcap")
    loop.step(1)
    assert named.result(0) == {"ok": True, "path": str(rec / "run-1.mcap")}
    stopped = loop.commands.record_stop()
    loop.step(1)
    assert stopped.result(0)["ok"]
    default = loop.commands.record_start()
    loop.step(1)
    reply = default.result(0)
    assert reply["ok"] and Path(reply["path"]).parent == rec
    assert Path(reply["path"]).name.startswith("sher-")


def test_path_files_only_from_the_path_directories(dirs: tuple[Path, Path, Path]) -> None:
    rec, paths, outside = dirs
    commands = api(rec, paths)
    for name in ("../outside/x.json", "/etc/x.json", "a/../x.json", "./x.json"):
        assert "relative name" in refusal(commands, "trajectory/start", {"path": name})
    (outside / "secret.json").write_text(json.dumps(GOOD_PATH))
    (paths / "escape.json").symlink_to(outside / "secret.json")
    (paths / "sub").symlink_to(outside)
    os.mkfifo(paths / "fifo.json")
    (paths / "dir.json").mkdir()
    (paths / "nested").mkdir()
    (paths / "nested" / "ok.json").write_text(json.dumps(GOOD_PATH))
    messages = {}
    for name in ("escape.json", "sub/secret.json", "fifo.json", "dir.json", "missing.json"):
        messages[name] = refusal(commands, "trajectory/start", {"path": name})
    # Present outside (through a symlink), not a regular file, or absent: the same answer.
    assert len({m.replace(repr(n), "NAME") for n, m in messages.items()}) == 1, messages
    assert "no such path file" in messages["missing.json"]
    loop = ControlLoop(ServerConfig(files=FilesConfig(str(rec), (str(paths),))))
    ticket = loop.commands.start_trajectory("nested/ok.json")
    loop.step(1)
    assert ticket.result(0) == {"ok": True, "points": 3}


def test_the_refusal_does_not_tell_whether_a_file_exists(tmp_path: Path) -> None:
    """The same name, once naming an existing file outside and once nothing: one message."""
    replies = []
    for exists in (True, False):
        root = tmp_path / str(exists)
        (root / "paths").mkdir(parents=True)
        (root / "elsewhere").mkdir()
        if exists:
            (root / "elsewhere" / "x.json").write_text(json.dumps(GOOD_PATH))
        (root / "paths" / "up").symlink_to(root / "elsewhere")
        commands = CommandApi(FilesConfig(str(root / "rec"), (str(root / "paths"),)))
        replies.append(commands.call("trajectory/start", {"path": "up/x.json"}).result(0))
    assert replies[0] == replies[1] and replies[0]["ok"] is False
    assert str(tmp_path) not in replies[0]["error"]
