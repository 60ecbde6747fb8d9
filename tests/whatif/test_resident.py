"""``corelnav serve``: a fork handed to a resident process is the fork the command makes itself.

Specification (``corelnav/resident.py``): with a server of this user and this code on the
socket, ``whatif`` runs there — same log bytes, digest and output as in its own process,
with the client's working directory, environment and exit code — however many forks
the server has made before; a server of other code, a dead socket file or
``CORELNAV_NO_SERVE`` leave the fork where it was typed; a client's Ctrl-C stops the
fork it asked for (interrupted, exit 130) and not the server; an idle server exits.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from corelnav import resident
from engine.events.log import read_log

ENTRY = Path(sys.executable).parent / "corelnav"


@pytest.fixture(scope="module")
def sock_dir() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="cn-", dir="/tmp"))  # AF_UNIX paths are short (108 bytes)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _env(sock: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != resident.NO_SERVE_ENV}
    return {**env, resident.SOCKET_ENV: str(sock), **extra}


def _start(sock: Path, *args: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([str(ENTRY), "serve", *args], env=_env(sock), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    said = []
    while not said or "serving whatif" not in said[-1]:  # said once it is ready (a warning may come first)
        said.append(proc.stderr.readline())
        assert said[-1], "".join(said)  # it exited without saying so
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="module")
def server(sock_dir: Path) -> Iterator[Path]:
    sock = sock_dir / "s.sock"
    proc = _start(sock)
    yield sock
    _stop(proc)


def _whatif(sock: Path, cwd: Path, *args: str, here: bool = False) -> subprocess.CompletedProcess[str]:
    env = _env(sock, **({resident.NO_SERVE_ENV: "1"} if here else {}))
    return subprocess.run([str(ENTRY), "whatif", *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=300)


def _json(p: subprocess.CompletedProcess[str]) -> dict:
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_a_fork_handed_to_the_server_is_the_fork_made_here(parent: Path, server: Path, tmp_path: Path) -> None:
    args = [str(parent), "--from-tick", "20", "--set", "planning.node_spacing_m=0.6", "--json"]
    there = _json(_whatif(server, tmp_path, *args, "--out", "there.mcap"))
    here = _json(_whatif(server, tmp_path, *args, "--out", "here.mcap", here=True))
    assert there["timing"]["resident"] is True and here["timing"]["resident"] is False
    assert (tmp_path / "there.mcap").read_bytes() == (tmp_path / "here.mcap").read_bytes()  # relative to the client's cwd
    assert there["digest"] == here["digest"] != there["parent_digest"]
    assert there["first_difference"] == here["first_difference"] is not None


def test_forks_in_one_server_do_not_depend_on_the_forks_before(parent: Path, server: Path, tmp_path: Path) -> None:
    digests = []
    for i, tick in enumerate((30, 5, 30, 0)):
        info = _json(_whatif(server, tmp_path, str(parent), "--from-tick", str(tick), "--out", f"f{i}.mcap", "--json"))
        assert info["timing"]["resident"] is True
        digests.append(info["digest"])
    assert len(set(digests)) == 1 and digests[0] == info["parent_digest"]  # the logged policy: the original run, every time
    assert (tmp_path / "f0.mcap").read_bytes() == (tmp_path / "f2.mcap").read_bytes()


def test_bad_input_handed_over_is_the_clients_one_line_and_exit_2(parent: Path, server: Path, tmp_path: Path) -> None:
    args = [str(parent), "--from-tick", "9999", "--out", "x.mcap"]
    there, here = _whatif(server, tmp_path, *args), _whatif(server, tmp_path, *args, here=True)
    assert there.returncode == here.returncode == 2
    assert there.stderr == here.stderr and len(there.stderr.strip().splitlines()) == 1


def test_the_server_refuses_other_code_and_other_commands(server: Path) -> None:
    def ask(request: dict) -> dict:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.connect(str(server))
            s.sendall(json.dumps(request).encode() + b"\n")
            return json.loads(s.makefile("rb").readline())

    base = {"cwd": "/", "env": {}}
    assert "another version" in ask({**base, "argv": ["whatif", "x"], "fingerprint": "someone else's"})["refused"]
    from corelnav.fingerprint import source_fingerprint

    assert "only whatif" in ask({**base, "argv": ["--version"], "fingerprint": source_fingerprint()})["refused"]


def test_a_socket_nobody_listens_on_leaves_the_fork_here(parent: Path, sock_dir: Path, tmp_path: Path) -> None:
    dead = sock_dir / "dead.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(dead))
    s.close()  # the file stays, nothing listens
    info = _json(_whatif(dead, tmp_path, str(parent), "--from-tick", "10", "--out", "f.mcap", "--json"))
    assert info["timing"]["resident"] is False and info["digest"] == info["parent_digest"]


def test_a_clients_ctrl_c_stops_its_fork_not_the_server(parent: Path, server: Path, tmp_path: Path) -> None:
    out = tmp_path / "long.mcap"
    # from tick 0: the whole budget (45 ticks, a second or two in a warm server) is left to run
    client = subprocess.Popen([str(ENTRY), "whatif", str(parent), "--from-tick", "0", "--set", "planning.node_spacing_m=0.6",
                               "--out", str(out)], env=_env(server), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    partial = out.with_name(out.name + ".partial")  # the log being written (renamed to OUT when it closes)
    while not partial.exists() and time.monotonic() < deadline:  # the server has started the fork's log
        time.sleep(0.02)
    time.sleep(0.3)  # into the loop (a Ctrl-C before it, while the prefix is copied, leaves no log, as in a local fork)
    client.send_signal(signal.SIGINT)
    _stdout, stderr = client.communicate(timeout=120)
    assert client.returncode == 130, stderr
    events, report = read_log(out)
    assert report.intact and type(events[-1]).__name__ == "MissionEnded" and events[-1].reason == "interrupted"
    again = _json(_whatif(server, tmp_path, str(parent), "--from-tick", "10", "--out", "after.mcap", "--json"))
    assert again["timing"]["resident"] is True


def test_a_second_server_on_the_socket_is_refused(server: Path) -> None:
    p = subprocess.run([str(ENTRY), "serve"], env=_env(server), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "already answers there" in p.stderr


def test_an_idle_server_exits_and_removes_its_socket(sock_dir: Path) -> None:
    sock = sock_dir / "idle.sock"
    proc = _start(sock, "--idle-timeout", "0.5")
    try:
        assert proc.wait(timeout=60) == 0
        assert proc.stderr is not None and "stopped (idle for 0.5 s)" in proc.stderr.read()
        assert not sock.exists()
    finally:
        _stop(proc)


def test_a_request_runs_in_the_clients_directory_and_environment(tmp_path: Path) -> None:
    before_cwd, before_env = os.getcwd(), dict(os.environ)
    with resident._as_client({"cwd": str(tmp_path), "env": {"ONLY": "this"}}) as (out, err):
        print("to the client")
        print("warning", file=sys.stderr)
        assert os.getcwd() == str(tmp_path) and dict(os.environ) == {"ONLY": "this"}
    assert (out.getvalue(), err.getvalue()) == ("to the client\n", "warning\n")
    assert os.getcwd() == before_cwd and dict(os.environ) == before_env


def test_an_inspect_not_yet_cached_is_summarized_by_the_server(server: Path, tmp_path: Path) -> None:
    """The client imports nothing the summary needs; it prints what a local inspect prints, and
    the server leaves the summary in the client's cache for the next inspect."""
    log = Path(__file__).resolve().parents[1] / "golden" / "mixed-2-corelnav.mcap"
    code = ("import json, sys\nfrom corelnav.cli import main\ncode = 0\n"
            "try:\n    main(sys.argv[1:], prog_name='corelnav')\nexcept SystemExit as e:\n    code = e.code\n"
            "print(json.dumps(sorted(m for m in ('numpy', 'pydantic', 'cv2', 'mcap') if m in sys.modules)), file=sys.stderr)\n"
            "sys.exit(code)\n")
    there = subprocess.run([sys.executable, "-c", code, "inspect", str(log), "--json"], capture_output=True, text=True, timeout=300,
                           env=_env(server, CORELNAV_CACHE_DIR=str(tmp_path / "cache")))
    here = subprocess.run([str(ENTRY), "inspect", str(log), "--json"], capture_output=True, text=True, timeout=300,
                          env=_env(server, CORELNAV_CACHE_DIR=str(tmp_path / "other"), **{resident.NO_SERVE_ENV: "1"}))
    assert there.returncode == here.returncode == 0, there.stderr
    assert there.stdout == here.stdout
    assert json.loads(there.stderr.strip().splitlines()[-1]) == []
    assert len(list((tmp_path / "cache" / "summaries").glob("*.json"))) == 1
